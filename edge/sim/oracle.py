"""An oracle detector: the field's true plants as perfect instances, for the closed-loop test.

With it, every centimetre the scoring sprayer measures comes from the geometry and timing chain
(camera model, pixel to ground, association, the time base, nozzle timing), not from a model.

``infer(frame_rgb)`` gets only the image, so the oracle first finds where the cart was when the
frame was captured: it registers the frame against the field image along the strip (normalised
cross-correlation of the green channel on a grid of frame pixels, each mapped to the field with
the camera model), searching the positions the cart held in the last ``max_age_s`` (from the
shared ``CartMotion``), coarse on a blurred copy at 1 mm steps, then fine at 0.1 mm. Then every
plant whose centre is in view becomes one instance: its box (the projected polygon's) and, as
its probability map, the NSPM of its true skeleton (eq. (3): a Gaussian of the distance to the
leaf segments, summed and clipped to 1), rendered at the decoder's working size and pasted at box
resolution (σ default: the shipped model's ``nutsedge.sigma_px`` 6.4 px at a 1200 px
wide frame, scaled to the camera's width), so the daemon's skeleton decoder finds the centre as it would from a perfect model.
"""

from __future__ import annotations

import time
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from calib.model import CameraModel
from edge.field import Field
from edge.inference import InferenceResult, Instance
from edge.sim.motion import CartMotion

FloatArray = npt.NDArray[np.float32]


def nspm_map(segments_px: npt.NDArray[np.floating], shape_hw: tuple[int, int], sigma_px: float) -> FloatArray:
    """eq. (3) over a [h, w] map: the sum over leaf segments of exp(-d² / 2σ²), clipped to 1; pixel
    centres at +0.5 (as train/synth/nspm.py nspm_box, which edge may not import)."""
    h, w = shape_hw
    out = np.zeros((h, w), np.float32)
    seg = np.asarray(segments_px, np.float32).reshape(-1, 4)
    if h == 0 or w == 0 or len(seg) == 0:
        return out
    us = np.arange(w, dtype=np.float32)[None, :] + 0.5
    vs = np.arange(h, dtype=np.float32)[:, None] + 0.5
    k = np.float32(-0.5 / (sigma_px * sigma_px))
    for u1, v1, u2, v2 in seg:
        du, dv = u2 - u1, v2 - v1
        len2 = max(float(du * du + dv * dv), 1e-12)
        t = np.clip(((us - u1) * du + (vs - v1) * dv) / len2, 0.0, 1.0)
        eu, ev = us - u1 - t * du, vs - v1 - t * dv
        out += np.exp((eu * eu + ev * ev) * k)
    np.clip(out, 0.0, 1.0, out=out)
    return out


class OracleDetector:
    """``infer(frame_rgb) -> InferenceResult`` with the field's true plants (module docstring)."""

    runtime_name = "oracle"

    def __init__(
        self,
        *,
        field_map: Field,
        camera: CameraModel,
        motion: CartMotion,
        max_age_s: float = 0.6,
        sigma_px: float | None = None,
        map_side_px: int = 80,
        grid_step_px: int = 8,
        mode: Literal["skeleton", "point"] = "skeleton",
    ) -> None:
        """``mode``: "skeleton" (the NSPM of the true skeleton: the chain with the decoder) or
        "point" (a round Gaussian at the true centre, whose decoded centre is its centroid: the
        chain without the decoder's own error)."""
        if mode not in ("skeleton", "point"):
            raise ValueError(f"oracle mode: 'skeleton' or 'point', got {mode!r}")
        self.mode = mode
        self.field = field_map
        self.camera = camera
        self.motion = motion
        self.max_age_s = max_age_s
        w_px = camera.image_size_wh[0]
        self.sigma_px = 6.4 * w_px / 1200 if sigma_px is None else sigma_px
        self.map_side_px = map_side_px
        self.last_cart_x_m: float | None = None
        self.last_ncc: float | None = None
        img = field_map.load_image()
        self._green = np.ascontiguousarray(img[..., 1], dtype=np.float32)
        self._green_blur = np.asarray(cv2.GaussianBlur(self._green, (0, 0), 3.0), np.float32)
        w, h = camera.image_size_wh
        self._fine = self._grid(w, h, max(grid_step_px, 1))
        self._coarse = self._grid(w, h, max(grid_step_px, 1) * 3)

    def _grid(self, w: int, h: int, step: int) -> tuple[npt.NDArray[np.intp], FloatArray, FloatArray]:
        """Frame pixels (u, v) every ``step`` px, with their field column and row at cart x = 0."""
        us, vs = np.meshgrid(np.arange(step // 2, w, step), np.arange(step // 2, h, step))
        uv = np.stack([us.ravel(), vs.ravel()], 1)
        ground = self.camera.pixel_to_ground(uv.astype(np.float64))
        ppm = self.field.px_per_m
        col = ((ground[:, 1] + self.field.width_m / 2) * ppm - 0.5).astype(np.float32)
        row0 = (ground[:, 0] * ppm - 0.5).astype(np.float32)
        return uv, col, row0

    # ----------------------------------------------------------------- registration

    def _ncc(
        self,
        image: FloatArray,
        grid: tuple[npt.NDArray[np.intp], FloatArray, FloatArray],
        xs_m: npt.NDArray[np.float64],
        frame: FloatArray,
    ) -> FloatArray:
        """NCC [K] of the frame's grid samples with the field's at each candidate cart x [K]."""
        uv, col, row0 = grid
        frame_vals = frame[uv[:, 1], uv[:, 0]]
        ppm = np.float32(self.field.px_per_m)
        map_y = (row0[None, :] + (xs_m.astype(np.float32) * ppm)[:, None]).astype(np.float32)
        map_x = np.ascontiguousarray(np.broadcast_to(col[None, :], map_y.shape), dtype=np.float32)
        sampled = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        a = sampled - sampled.mean(axis=1, keepdims=True)
        b = frame_vals - frame_vals.mean()
        num = a @ b
        den = np.sqrt((a * a).sum(axis=1) * float((b * b).sum())) + 1e-6
        return np.asarray(num / den, np.float32)

    def locate(self, frame_rgb: npt.NDArray[np.uint8]) -> float:
        """The cart's field x when ``frame_rgb`` was captured (see the module docstring)."""
        now = time.monotonic_ns()
        x_hi = self.motion.position_m(now) + 0.002
        x_lo = self.motion.position_m(now - int(self.max_age_s * 1e9)) - 0.002
        g = np.ascontiguousarray(frame_rgb[..., 1], dtype=np.float32)
        g_blur = np.asarray(cv2.GaussianBlur(g, (0, 0), 3.0), np.float32)
        coarse = np.arange(x_lo, x_hi + 1e-3, 1e-3)
        best = float(coarse[int(np.argmax(self._ncc(self._green_blur, self._coarse, coarse, g_blur)))])
        fine = np.arange(best - 2e-3, best + 2e-3 + 1e-5, 1e-4)
        ncc = self._ncc(self._green, self._fine, fine, g)
        k = int(np.argmax(ncc))
        x = float(fine[k])
        if 0 < k < len(fine) - 1:  # parabola through the peak
            c0, c1, c2 = float(ncc[k - 1]), float(ncc[k]), float(ncc[k + 1])
            den = c0 - 2 * c1 + c2
            if den < 0:
                x += 1e-4 * 0.5 * (c0 - c2) / den
        self.last_ncc = float(ncc[k])
        return x

    # ----------------------------------------------------------------- instances

    def infer(self, frame_rgb: npt.NDArray[np.uint8]) -> InferenceResult:
        t0 = time.perf_counter()
        x_cart = self.locate(frame_rgb)
        self.last_cart_x_m = x_cart
        t1 = time.perf_counter()
        h, w = frame_rgb.shape[:2]
        instances: list[Instance] = []
        for p in self.field.plants:
            c_uv = self.camera.ground_to_pixel(np.array([[p.center_m[0] - x_cart, p.center_m[1]]]))[0]
            if not (np.all(np.isfinite(c_uv)) and 0 <= c_uv[0] < w and 0 <= c_uv[1] < h):
                continue
            if self.mode == "point":
                instances.append(self._point_instance(c_uv, w, h))
                continue
            inst = self._skeleton_instance(p.polygon_m, p.skeleton_m, x_cart, w, h)
            if inst is not None:
                instances.append(inst)
        t2 = time.perf_counter()
        return InferenceResult(
            instances=tuple(instances),
            timings_ms={"oracle_locate": (t1 - t0) * 1e3, self.runtime_name: (t2 - t1) * 1e3},
        )

    def _point_instance(self, c_uv: npt.NDArray[np.float64], w: int, h: int) -> Instance:
        r = int(np.ceil(6 * self.sigma_px)) + 2  # 3 σ of the blob (σ_blob = 2 σ)
        u0, v0 = int(np.floor(c_uv[0])) - r, int(np.floor(c_uv[1])) - r
        us = np.arange(u0, u0 + 2 * r + 1, dtype=np.float64) + 0.5 - c_uv[0]
        vs = np.arange(v0, v0 + 2 * r + 1, dtype=np.float64) + 0.5 - c_uv[1]
        g = np.exp(-(vs[:, None] ** 2 + us[None, :] ** 2) / (2 * (2 * self.sigma_px) ** 2)).astype(np.float32)
        cu0, cv0 = max(u0, 0), max(v0, 0)
        cu1, cv1 = min(u0 + 2 * r + 1, w), min(v0 + 2 * r + 1, h)
        prob = np.ascontiguousarray(g[cv0 - v0 : cv1 - v0, cu0 - u0 : cu1 - u0])
        return Instance(
            box_xyxy_px=(float(cu0), float(cv0), float(cu1), float(cv1)),
            score=1.0,
            prob_box=prob,
            offset_uv_px=(cu0, cv0),
        )

    def _skeleton_instance(
        self,
        polygon_m: npt.NDArray[np.float32],
        skeleton_m: npt.NDArray[np.float32],
        x_cart: float,
        w: int,
        h: int,
    ) -> Instance | None:
        poly = polygon_m.astype(np.float64).reshape(-1, 2).copy()
        seg = skeleton_m.astype(np.float64).reshape(-1, 4).copy()
        if len(poly) == 0 or len(seg) == 0:
            return None
        poly[:, 0] -= x_cart
        seg[:, [0, 2]] -= x_cart
        poly_uv = self.camera.ground_to_pixel(poly)
        seg_uv = self.camera.ground_to_pixel(seg.reshape(-1, 2)).reshape(-1, 4)
        u0, v0 = (max(int(np.floor(c)), 0) for c in np.nanmin(poly_uv, axis=0))
        u1 = int(min(np.ceil(np.nanmax(poly_uv[:, 0])), w))
        v1 = int(min(np.ceil(np.nanmax(poly_uv[:, 1])), h))
        bw, bh = u1 - u0, v1 - v0
        if bw < 2 or bh < 2:
            return None
        s = min(1.0, self.map_side_px / max(bw, bh))
        sh, sw = max(int(round(bh * s)), 1), max(int(round(bw * s)), 1)
        seg_map = (seg_uv - np.array([u0, v0, u0, v0])) * np.array([sw / bw, sh / bh, sw / bw, sh / bh])
        small = nspm_map(seg_map, (sh, sw), self.sigma_px * s)
        prob = cv2.resize(small, (bw, bh), interpolation=cv2.INTER_LINEAR)
        return Instance(
            box_xyxy_px=(float(u0), float(v0), float(u1), float(v1)),
            score=1.0,
            prob_box=np.asarray(prob, np.float32),
            offset_uv_px=(u0, v0),
        )
