"""Skeleton decoder, paper III-B.4: P_o of one plant -> skeleton pixels S_o, leaf segments, centre.

Steps (all array operations with OpenCV / numpy; no per-pixel Python loops):

0. Resolution: a map whose longer side exceeds ``max_map_side_px`` is reduced (cv2.INTER_AREA)
   and decoded with its pixel-valued parameters scaled to it; the model's map carries no more
   detail than its 28×28 RoI cells, so decoding it at box resolution (150-300 px) only costs.
1. Pre-processing: morphological dilation then erosion (a closing) and a Gaussian blur, which
   smooth the model's probability map P_o (III-B.4).
2. Non-maximum-suppression skeleton selection as in Hi-Fi: the direction across the ridge
   comes from the structure tensor of the smoothed map (cv2.Sobel, one cv2.GaussianBlur); a
   pixel above ``threshold`` survives when it is a maximum across the ridge (direction
   quantised to 4, compared with its two neighbours by gathers) and the map really curves down
   across it (a plateau is no ridge). The parabola through the three gives the ridge's sub-pixel
   position across it.
3. Thinning to one-pixel 8-connected lines (vectorised Zhang-Suen over the on-pixels only, with
   a 256-entry look-up table; ``cv2.ximgproc`` is not in opencv-python-headless), removal of
   tiny components, and of staircase corners (so a line has one pixel per step, like the
   labels drawn by cv2.line).
4. Leaves: a first centre guess is the deepest point of the map's star-shaped core; the ridge
   pixels outside a disk around it are split into leaves by their angle around it, and every
   leaf gets a line (Huber-weighted least squares, all leaves at once) clipped to its pixels'
   extent. The plant centre (the spray target) is the weighted least-squares meeting point of
   the leaf lines, refined with Cauchy weights; the leaves are then split and fitted once more
   around it. With fewer than two leaves, near-parallel leaves, or a point far outside the map,
   the centre falls back to the probability-weighted centroid of the map (``centre_method``).
5. Tips: the ridge stops at a leaf's tip (optionally trimmed, see ``nspm_sigma_px``). Inner
   ends: near the centre the leaves' Gaussians add up to a plateau (clipped at 1) that has no
   ridge, so each leaf is extended along its line to the centre, and those bridges are drawn
   into the skeleton mask, which is then connected through the centre.

Coordinates: pixel (col, row) of a map is the point (col + 0.5, row + 0.5) of that map, the
convention of the labels' segments (train/synth/nspm.py); ``offset_uv_px`` (the map's top-left
pixel in the frame) turns map coordinates into frame coordinates (u, v) px. A reduced map's
continuous coordinates are the input's times (s_x, s_y) = (reduced w / w, reduced h / h)
exactly, which is how cv2.resize places pixel centres.

Modules, one step each: ``params`` (DecoderParams, DecodedPlant), ``thinning`` (step 3's thinning),
``ridges`` (steps 1-3: smoothing, across-ridge NMS, ridge pixels), ``leaves`` (steps 4-5: leaves
and the centre), ``decode`` (step 0 and the entry points ``decode_instance`` / ``decode_frame``,
``box_map_from_roi``).
"""

from __future__ import annotations

from edge.skeleton.decode import (
    box_map_from_roi,
    decode_frame,
    decode_instance,
    params_at_scale,
    reduced_map_shape,
)
from edge.skeleton.leaves import (
    lines_meeting_point,
)
from edge.skeleton.params import (
    DEFAULT_MAX_MAP_SIDE_PX,
    DEFAULT_NSPM_SIGMA_PX,
    BoolArray,
    CentreMethod,
    DecodedPlant,
    DecoderParams,
    F64Array,
    FloatArray,
    IntArray,
)
from edge.skeleton.ridges import (
    ridge_nms,
    ridge_orientation,
    skeleton_pixels,
    smooth_map,
)
from edge.skeleton.thinning import (
    remove_staircases,
    thin,
)

__all__ = [
    "DEFAULT_MAX_MAP_SIDE_PX",
    "DEFAULT_NSPM_SIGMA_PX",
    "BoolArray",
    "CentreMethod",
    "DecodedPlant",
    "DecoderParams",
    "F64Array",
    "FloatArray",
    "IntArray",
    "box_map_from_roi",
    "decode_frame",
    "decode_instance",
    "lines_meeting_point",
    "params_at_scale",
    "reduced_map_shape",
    "remove_staircases",
    "ridge_nms",
    "ridge_orientation",
    "skeleton_pixels",
    "smooth_map",
    "thin",
]
