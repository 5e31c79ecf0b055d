"""Pure conversions from the loop's arrays (frame pixels) to what Rerun draws (logged-image pixels,
colours, JPEG bytes), and the bounded set of targets the map shows. Empty input is allowed
everywhere; nothing here calls Rerun."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge.recording.entities import MAP_TARGETS

FloatArray = npt.NDArray[np.float64]
MaskInput = Sequence[tuple[npt.NDArray[Any], tuple[int, int]]] | npt.NDArray[Any]
"""Per instance ``(map [h, w], offset (u, v) px)``, or one frame composite [H, W]."""

# One colour per plant index (cycled), so a plant's box, outline, skeleton and centre match.
_PALETTE = np.array(
    [
        [255, 99, 71],
        [65, 105, 225],
        [255, 215, 0],
        [50, 205, 50],
        [238, 130, 238],
        [0, 206, 209],
        [255, 140, 0],
        [186, 85, 211],
    ],
    dtype=np.uint8,
)


# --- pure conversions (frame pixels -> logged-image pixels), empty input allowed -------------


def scale_uv_px(uv_px: npt.ArrayLike, scale: float) -> FloatArray:
    """(u, v) frame px [N, 2] -> logged-image px [N, 2]: the point u is at u·s (pixel edges scale)."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    return uv * scale


def skeleton_strips_px(
    skeletons_px: Sequence[npt.ArrayLike], scale: float
) -> tuple[list[FloatArray], npt.NDArray[np.int64]]:
    """Leaf segments per plant ([K, 4] u1, v1, u2, v2 frame px) -> 2-point strips and their plant index."""
    strips: list[FloatArray] = []
    plant: list[int] = []
    for i, seg in enumerate(skeletons_px):
        s = np.asarray(seg, dtype=np.float64).reshape(-1, 4) * scale
        strips.extend(s.reshape(-1, 2, 2))
        plant.extend([i] * len(s))
    return strips, np.asarray(plant, dtype=np.int64)


def mask_outlines_px(
    masks: MaskInput,
    scale: float,
    *,
    level: float = 0.5,
) -> tuple[list[FloatArray], npt.NDArray[np.int64]]:
    """Outlines of masks or P_o, in logged-image px, with the instance index of each outline.

    ``masks`` is either one ``(map [h, w], offset (u, v) px)`` per instance (what
    ``edge.skeleton.box_map_from_roi`` returns: a probability map over the box) or one frame
    composite [H, W]: integer instance labels (0 = background, i + 1 = instance i) or a float map.
    A float map is cut at ``level`` × its own peak, so a sigmoid mask (peak ~1) and a KL-trained
    P_o (eq. (5)-(6), peak well below 1) both outline the plant. Map pixel (col, row) is the
    point (col + 0.5, row + 0.5) of the map (the labels' convention, train/synth/nspm.py).
    """
    outlines: list[FloatArray] = []
    owner: list[int] = []

    def add(binary: npt.NDArray[np.uint8], offset: tuple[int, int], index: int) -> None:
        contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            if len(c) < 2:
                continue
            pts = c.reshape(-1, 2).astype(np.float64) + 0.5 + np.asarray(offset, np.float64)
            outlines.append(np.vstack([pts, pts[:1]]) * scale)
            owner.append(index)

    def cut(prob: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
        peak = float(prob.max()) if prob.size else 0.0
        if not peak > 0:
            return np.zeros(prob.shape, np.uint8)
        return (prob >= level * peak).astype(np.uint8)

    if isinstance(masks, np.ndarray):
        frame = masks
        if frame.size == 0:
            return outlines, np.zeros(0, np.int64)
        if np.issubdtype(frame.dtype, np.integer):
            for label in np.unique(frame):
                if label > 0:
                    add((frame == label).astype(np.uint8), (0, 0), int(label) - 1)
        else:
            add(cut(frame.astype(np.float32)), (0, 0), 0)
    else:
        for i, (prob, offset) in enumerate(masks):
            arr = np.asarray(prob, dtype=np.float32)
            if arr.ndim == 2 and arr.size:
                add(cut(arr), (int(offset[0]), int(offset[1])), i)
    return outlines, np.asarray(owner, dtype=np.int64)


def plant_colours(indices: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """RGB [N, 3] colour of each plant index or track id (cycled palette); a negative one (no
    track) is grey."""
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    out = _PALETTE[idx % len(_PALETTE)]
    out[idx < 0] = _NO_TRACK_RGB
    return out


_NO_TRACK_RGB = np.array([160, 160, 160], np.uint8)
NUTSEDGE_RGB = (50, 205, 50)
"""The class colour in the annotation context (instances take their track's colour)."""
PEAK_RGB = (255, 0, 255)
"""Centre-map peaks (camera/peaks): one colour for all, small points under the plants' centres."""


def owner_colours(owner: npt.ArrayLike, track_ids: npt.NDArray[np.int64] | None) -> npt.NDArray[np.uint8]:
    """Colours of items owned by detection ``owner`` [K]: by that detection's track id if known."""
    own = np.asarray(owner, np.int64).reshape(-1)
    if track_ids is None or len(track_ids) == 0:
        return plant_colours(own)
    return plant_colours(np.where(own < len(track_ids), track_ids[np.minimum(own, len(track_ids) - 1)], -1))


def encode_jpeg(image_rgb: npt.NDArray[np.uint8], quality: int) -> bytes:
    """RGB (or grey) uint8 -> JPEG bytes (OpenCV, faster than the SDK's PIL ``compress``)."""
    img = image_rgb if image_rgb.ndim == 2 else cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image_rgb.shape}")
    return buf.tobytes()


# --- the map's targets ---------------------------------------------------------------------


class MapTargets:
    """The newest ``capacity`` targets sent, by target id, in the field-map frame (metres).

    A target sent again (its track moved) moves to where it was sent last and counts as the
    newest; past ``capacity`` the oldest is forgotten, so a shift of targets stays bounded."""

    def __init__(self, *, capacity: int = MAP_TARGETS) -> None:
        if capacity < 1:
            raise ValueError(f"capacity: must be >= 1, got {capacity}")
        self.capacity = capacity
        self._xyz_m: dict[int, tuple[float, float, float]] = {}  # insertion order: oldest first
        self._radius_m: dict[int, float] = {}

    def __len__(self) -> int:
        return len(self._xyz_m)

    def add(self, target_id: int, xyz_map_m: Sequence[float], radius_m: float) -> None:
        """Note one target sent at ``xyz_map_m`` (x along the strip, y across, z ground)."""
        self._xyz_m.pop(target_id, None)
        self._radius_m.pop(target_id, None)
        self._xyz_m[target_id] = (float(xyz_map_m[0]), float(xyz_map_m[1]), float(xyz_map_m[2]))
        self._radius_m[target_id] = float(radius_m)
        while len(self._xyz_m) > self.capacity:
            oldest = next(iter(self._xyz_m))
            del self._xyz_m[oldest], self._radius_m[oldest]

    def ids(self) -> list[int]:
        """Target ids held, oldest first."""
        return list(self._xyz_m)

    def xyz_m(self) -> FloatArray:
        """FloatArray[N, 3] of the targets held, in :meth:`ids` order."""
        return np.asarray(list(self._xyz_m.values()), np.float64).reshape(-1, 3)

    def radii_m(self) -> FloatArray:
        """FloatArray[N] of their spray radii."""
        return np.asarray(list(self._radius_m.values()), np.float64)
