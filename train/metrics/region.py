"""Region overlap, paper III-C.1, eq. (7)-(8).

I_S = {(u, v) | p_S(x_uv) > t} from the NSPM P_S of the human skeleton (eq. (7)), I_o the same
from the model's P_o, and r_IoU = |I_S ∩ I_o| / |I_S ∪ I_o| (eq. (8)).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

DEFAULT_T = 0.5
"""t of eq. (7); the paper gives no value. 0.5 on the σ = 12 px NSPM is the band within 14 px of a
midrib (exp(-d²/2σ²) = 0.5), about the width of a nutsedge leaf plus its labelling error, and the
usual mask binarisation threshold of a Mask R-CNN."""


def threshold_region(prob: npt.NDArray[np.floating], t: float = DEFAULT_T) -> npt.NDArray[np.bool_]:
    """I = {p > t} of eq. (7) (strict, as the paper writes it); NaN counts as below."""
    p = np.asarray(prob)
    return np.nan_to_num(p, nan=-np.inf) > t


def region_iou(p_s: npt.NDArray[np.floating], p_o: npt.NDArray[np.floating], t: float = DEFAULT_T) -> float:
    """r_IoU of eq. (8) between two maps of the same shape (same frame region).

    Both regions empty (0/0): NaN — there is nothing to compare, and a NaN fails both
    ``r_IoU >= 0.5`` and any mean it would otherwise distort (the callers say how they skip it).
    """
    a = np.asarray(p_s)
    b = np.asarray(p_o)
    if a.shape != b.shape:
        raise ValueError(
            f"region_iou: P_S has shape {a.shape} but P_o has {b.shape}; paste both onto one region"
        )
    i_s = threshold_region(a, t)
    i_o = threshold_region(b, t)
    union = int(np.count_nonzero(i_s | i_o))
    if union == 0:
        return math.nan
    return int(np.count_nonzero(i_s & i_o)) / union


def paste(
    prob: npt.NDArray[np.floating], offset_uv_px: tuple[int, int], region_xyxy_px: tuple[int, int, int, int]
) -> npt.NDArray[np.float32]:
    """A map placed at ``offset_uv_px`` in the frame, cut/zero-padded to an integer frame region.

    region_xyxy_px: (x0, y0, x1, y1), x1/y1 exclusive. What lies outside the map is 0.
    """
    x0, y0, x1, y1 = region_xyxy_px
    out = np.zeros((max(y1 - y0, 0), max(x1 - x0, 0)), dtype=np.float32)
    p = np.asarray(prob, dtype=np.float32)
    if p.ndim != 2 or out.size == 0 or p.size == 0:
        return out
    ou, ov = offset_uv_px
    h, w = p.shape
    ax0, ay0 = max(ou, x0), max(ov, y0)
    ax1, ay1 = min(ou + w, x1), min(ov + h, y1)
    if ax1 > ax0 and ay1 > ay0:
        out[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0] = p[ay0 - ov : ay1 - ov, ax0 - ou : ax1 - ou]
    return out
