"""The simulated camera (``camera.source = "sim:FIELD.json"``): a camera at a fixed pose on a cart
driving along a field strip (edge.field), rendering what it sees. Built by the simulator rig
(edge.sim.rig) for the daemon, and by the benchmarks, the doctor's self-test and the tests."""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np
import numpy.typing as npt

from calib.model import CameraModel
from edge.capture import CameraError, Frame, Grabbed
from edge.field import Field

CART_X_KEPT_FRAMES = 256
"""Frames whose cart position ``SimCamera.cart_x_m_of_frame`` still answers for."""


class SimCamera:
    """A camera at a fixed pose on a cart driving along a field strip (+x, y = 0).

    Each camera pixel's ground point (cart frame, via calib) is computed once, as fixed-point
    ``cv2.remap`` maps into a band of field rows; a frame is one remap of that band moved to the
    cart's position (rounded to a whole field pixel: 0.25 mm at 2000 px/m), plus motion blur (the
    cart's travel during the exposure, along the image's vertical axis) and exposure noise (a
    gain per frame and sensor noise per pixel, one ``cv2.addWeighted``). ``realtime`` paces
    frames at ``fps`` of wall time; without it, frame k is at simulated time k / fps whenever it
    is read (deterministic tests).

    The render costs ~9 ms of CPU per 1200×800 frame here (it was ~24 ms with float maps and
    numpy noise): on a 2-core cart simulator that CPU is the detector's. So ``grab`` only takes
    the capture instant and the cart's position; the image is rendered when the grab is
    retrieved, and the frames the grabber replaces unseen cost nothing (when realtime; unpaced,
    ``grab`` renders at once, or a grabbing thread would run to the strip's end in a blink).
    ``read`` does both.
    """

    develop_on_retrieve = True
    """False: render every grab at once, on the grabbing thread (benchmarks/bench_edge.py's
    comparison with a camera that costs CPU for every frame it produces)."""

    def __init__(
        self,
        *,
        field_map: Field,
        camera: CameraModel,
        fps: float,
        speed_mps: float,
        start_x_m: float = 0.0,
        exposure_ms: float = 2.0,
        exposure_noise: float = 0.03,
        realtime: bool = True,
        seed: int = 0,
        cart_x_at_mono_ns: Callable[[int], float] | None = None,
        laps: int = 1,
    ):
        """``cart_x_at_mono_ns``: the cart's field x at a monotonic instant (a shared clock, e.g. the
        scoring sprayer's ``CartMotion.position_m``); frames then show the cart where it is at
        their capture instant, paced or not, and ``speed_mps`` / ``start_x_m`` are unused.
        Default (None): frame k at ``start_x_m + speed_mps * k / fps``.

        ``laps``: how many times to drive the strip on the camera's own clock (0 = forever);
        frame indices keep counting across laps. Not with ``cart_x_at_mono_ns`` (one pass)."""
        if laps < 0 or (laps != 1 and cart_x_at_mono_ns is not None):
            raise CameraError(f"sim laps={laps}: must be >= 0, and 1 on a clock shared with the sprayer")
        self.name = f"sim:{field_map.path}"
        self.field = field_map
        self.camera = camera
        self.fps = fps
        self.speed_mps = speed_mps
        self.start_x_m = start_x_m
        self.exposure_s = exposure_ms / 1000.0
        self.exposure_noise = exposure_noise
        self.realtime = realtime
        self._cart_x_at_mono_ns = cart_x_at_mono_ns
        self._rng = np.random.default_rng(seed)
        self._image = field_map.load_image()
        w, h = camera.image_size_wh
        us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        ground = camera.pixel_to_ground(np.stack([us.ravel(), vs.ravel()], 1)).reshape(h, w, 2)
        if not np.all(np.isfinite(ground)):
            raise CameraError("the simulated camera sees above the horizon; check its calibration")
        ppm = field_map.px_per_m
        map_col = ((ground[..., 1] + field_map.width_m / 2) * ppm - 0.5).astype(np.float32)
        map_row0 = (ground[..., 0] * ppm - 0.5).astype(np.float32)
        # The band of field rows a frame can touch (one spare row each side for the bilinear
        # taps), and the maps relative to the band's first row, in OpenCV's fixed-point form.
        self._band_row0 = int(np.floor(map_row0.min())) - 1
        self._band_rows = int(np.ceil(map_row0.max())) + 2 - self._band_row0
        self._fixed_maps = cv2.convertMaps(map_col, map_row0 - np.float32(self._band_row0), cv2.CV_16SC2)
        self._float_maps = (map_col, map_row0)  # for a band that leaves the field (reflected border)
        self._max_ahead_m = float(ground[..., 0].max())
        self._m_per_px = camera.m_per_px_at_centre()
        self._index = 0
        self._t0 = time.monotonic()
        self.laps = laps
        self.lap = 1
        self._lap_first_index = 0
        self._noise_bank = self._make_noise_bank()
        self._cart_x_m_by_index: dict[int, float] = {}
        self.frames_rendered = 0
        """Images rendered so far: a grab the consumer never retrieves costs no render."""

    def _make_noise_bank(self) -> npt.NDArray[np.uint8]:
        """Per-pixel sensor noise (σ = 2 grey levels) as uint8 around 128: a bank of 4 fields
        drawn once, 64 px larger than the frame, of which each frame takes a random window (a
        view, no copy). Drawing 2.9 M normals per 1200×800 frame cost ~50 ms of CPU here, which
        the detector needs; a shifted bank looks the same frame to frame."""
        if self.exposure_noise <= 0:
            return np.zeros((1, 0, 0, 3), np.uint8)  # never read: no noise is added
        w, h = self.camera.image_size_wh
        bank = np.empty((4, h + 64, w + 64, 3), np.uint8)
        for layer in bank:  # one float32 layer at a time: a small peak in memory
            normal = self._rng.standard_normal(layer.shape, dtype=np.float32)
            layer[...] = np.clip(np.rint(normal * 2.0) + 128, 0, 255)
        return bank

    def _render(self, x_m: float) -> npt.NDArray[np.uint8]:
        """The field under the camera with the cart at ``x_m`` (before blur and noise)."""
        shift_rows = int(round(x_m * self.field.px_per_m))
        first = self._band_row0 + shift_rows
        if first >= 0 and first + self._band_rows <= self._image.shape[0]:
            band = self._image[first : first + self._band_rows]
            map1, map2 = self._fixed_maps
            # The camera sees a little past the strip's sides: reflected there, as the float path.
            return np.asarray(
                cv2.remap(band, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT), np.uint8
            )
        map_col, map_row0 = self._float_maps
        map_row = map_row0 + np.float32(shift_rows)
        return np.asarray(
            cv2.remap(self._image, map_col, map_row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT),
            np.uint8,
        )

    def cart_x_m_of_frame(self, index: int) -> float:
        """Where the cart was (field x, m) when frame ``index`` was captured: the truth a
        simulator knows and a camera does not (kept for the last CART_X_KEPT_FRAMES frames)."""
        try:
            return self._cart_x_m_by_index[index]
        except KeyError:
            raise KeyError(f"frame {index}: not among the last {CART_X_KEPT_FRAMES} frames grabbed") from None

    def cart_x_at(self, index: int) -> float:
        return self.start_x_m + self.speed_mps * (index - self._lap_first_index) / self.fps

    def grab(self) -> Grabbed | None:
        """The capture instant (paced at ``fps`` when realtime) and where the cart is then; the
        image is rendered when the result is retrieved. None at the end of the strip."""
        k = self._index
        shared = self._cart_x_at_mono_ns
        x = self.cart_x_at(k) if shared is None else shared(time.monotonic_ns())
        if x + self._max_ahead_m > self.field.length_m:
            if shared is not None or self.lap == self.laps:
                return None
            self.lap += 1  # the next lap, from the strip's start, same field and clock
            self._lap_first_index = k
            x = self.cart_x_at(k)
        if self.realtime:
            if k == 0:  # the clock starts at the first grab, not at construction (model load)
                self._t0 = time.monotonic()
            delay = self._t0 + k / self.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        t_mono, t_wall = time.monotonic_ns(), time.time_ns()
        speed_mps = self.speed_mps
        if shared is not None:  # the shared clock: where the cart is at this capture instant
            x = shared(t_mono)
            speed_mps = abs(shared(t_mono + int(self.exposure_s * 1e9)) - x) / max(self.exposure_s, 1e-9)
            if x + self._max_ahead_m > self.field.length_m:
                return None
        # The exposure's random draws are made here, on the grabbing thread: retrieval (on the
        # consumer's) touches no shared state but the read-only field and noise bank.
        gain = 1.0 + float(self._rng.normal(0.0, self.exposure_noise)) if self.exposure_noise > 0 else 1.0
        k_bank = int(self._rng.integers(len(self._noise_bank)))
        dy, dx = (int(v) for v in self._rng.integers(0, 64, 2))
        self._index += 1

        def develop() -> npt.NDArray[np.uint8]:
            return self._develop(x, speed_mps, gain, (k_bank, dy, dx))

        if not (self.realtime and self.develop_on_retrieve):
            # Unpaced, the render is what paces a grabbing thread (tests): develop now.
            image = develop()

            def develop() -> npt.NDArray[np.uint8]:
                return image

        self._cart_x_m_by_index[k] = x
        while len(self._cart_x_m_by_index) > CART_X_KEPT_FRAMES:
            del self._cart_x_m_by_index[next(iter(self._cart_x_m_by_index))]
        return Grabbed(index=k, t_mono_ns=t_mono, t_wall_ns=t_wall, develop=develop)

    def _develop(
        self, x_m: float, speed_mps: float, gain: float, noise_at: tuple[int, int, int]
    ) -> npt.NDArray[np.uint8]:
        """The exposure: the field under the camera, motion blur, gain and sensor noise."""
        self.frames_rendered += 1
        img = self._render(x_m)
        blur_px = int(round(speed_mps * self.exposure_s / self._m_per_px))
        if blur_px >= 2:
            img = np.asarray(cv2.blur(img, (1, blur_px)), np.uint8)
        if self.exposure_noise > 0:
            k, dy, dx = noise_at
            h, w = img.shape[:2]
            noise = self._noise_bank[k, dy : dy + h, dx : dx + w]
            # saturate(img · gain + (noise + 128) − 128): gain, noise and clipping in one pass.
            img = np.asarray(cv2.addWeighted(img, gain, noise, 1.0, -128.0), np.uint8)
        return img

    def read(self) -> Frame | None:
        grabbed = self.grab()
        return None if grabbed is None else grabbed.retrieve()

    def close(self) -> None:
        pass
