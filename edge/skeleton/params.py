"""The decoder's parameters (``DecoderParams``, paper III-B.4) and what it returns for one plant
(``DecodedPlant``), with the array type names the decoder's modules share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
F64Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
CentreMethod = Literal["median", "segments", "centroid", "head", "mean", "peak", "none"]

DEFAULT_NSPM_SIGMA_PX = 12.0
"""σ of the NSPM the model was trained on (eq. (3), paper IV-A.2); the model file carries it."""

DEFAULT_MAX_MAP_SIDE_PX = 80
"""Default of DecoderParams.max_map_side_px (see there)."""


@dataclass(frozen=True, kw_only=True)
class DecoderParams:
    """Parameters of the skeleton decoder, each default with the reason for it.

    Lengths (``*_px``, pixel counts, curvature per px²) are in frame px, i.e. px of the map at
    box resolution; where ``max_map_side_px`` reduces a map by s (map px per frame px), the
    decoder scales them to the reduced map (lengths × s, counts × s, curvature ÷ s²).

    close_kernel_px: 5 — side of the elliptic kernel of the dilation+erosion (a closing). A 28×28
        RoI map pasted over a 300 px box is ~11 px a cell, so bilinear up-sampling leaves
        shallow dents and cell seams along a leaf; a 5 px closing bridges them without merging
        leaves, which the NSPM (σ = 12 px) keeps > 20 px apart beyond the plateau at the centre.
        On a map reduced below 0.4× (see max_map_side_px) it is < 2 px and dropped: the
        INTER_AREA reduction has averaged the seams away already.
    blur_sigma_px: 2.0 — Gaussian blur after the closing. The second derivatives of the NMS
        step amplify pixel noise; 2 px removes it while moving a 12 px-wide ridge by < 1 px.
    threshold: 0.3 — minimum smoothed probability of a skeleton pixel. The NSPM is 1 on a midrib
        and a trained model's peak is lower (~0.7 on noisy maps), so 0.3 keeps faint leaves while
        staying above the background of a KL-trained map (which is ~0 outside the leaves).
    orientation_sigma_px: 3.0 — window (Gaussian σ) of the structure tensor that gives the
        direction across the ridge: the mean gradient direction of the ridge's two flanks. A
        window of ~¼ of the NSPM σ sees both flanks of a midrib yet stays local. Unlike the
        Hessian, this direction is right at a leaf's tip and at the end of the NSPM's flat
        midrib (there the map falls off along the leaf, so NMS along the leaf drops it).
    min_curvature: 1e-3 — minimum of minus the second difference across the ridge (probability
        / px²). A Gaussian ridge of peak p and σ 12 px has p / σ² ≈ 0.005 (p = 0.7), a flat
        plateau ~0; 1e-3 separates them, so a saturated blob yields no spurious maxima.
    min_component_px: 10 — thinned components smaller than this are noise, not leaves (a
        nutsedge leaf is 40-150 px long in a 1200×800 frame from 0.5 m).
    leaf_separation_deg: 15.0 — leaves closer than this in angle around the centre are one leaf.
        Two leaves < ~20° apart share one ridge of the σ = 12 px NSPM over most of their length
        anyway; 15° still separates the leaves of a typical 3-8 leaf rosette.
    centre_disk_px: 10.0 — radius of the disk around the first centre guess cut out of the
        skeleton to separate the leaves, about one leaf width (7-13 px).
    min_leaf_px: 6 — a leaf component needs this many pixels to get a line fitted.
    core_prior_weight: 0.002 — weight (share of the total leaf weight) of the first centre guess,
        the deepest point of the map's star-shaped core, in the leaves' meeting point. Lines
        meeting at a clear angle outweigh it (on 200 synthetic plants 0.02 doubled the p50
        centre error of clean maps from 1.0 to 1.9 px, the core guess being ~12 px off);
        two near-collinear leaves leave the position along them open and the core decides it.
    min_line_spread: 0.03 — smallest eigenvalue ratio of the lines' normal equations; 0.03 is
        two lines ~20° apart. Below it the leaves are (near-)parallel, e.g. one straight leaf
        split in two, the meeting point is ill-conditioned and the centroid is used instead.
    centre_margin_px: 16.0 — a meeting point further than this outside the map is rejected (the
        centre of a plant cut by the frame border may lie a little outside the frame, but a
        point far outside comes from a fit gone wrong).
    nspm_sigma_px: None — off. With σ (the training NSPM's, 12 px) the decoder trims
        σ·sqrt(2·ln(p_leaf / threshold)) px off each free tip, the ridge a Hessian-directed NMS
        keeps in the Gaussian tail beyond a tip. The structure-tensor direction already stops
        the ridge at the tip: on 100 synthetic plants with tips 30 px inside the box the tip
        error was 0.7 px (p50) without trimming and 18.4 px with it, so it stays off.
    centre_peak_sigma_px: 8.0 — a check on the leaves' least-squares meeting point: where it is
        more than ``centre_agree_px`` from both the peak of the map blurred with this σ (where
        the leaves overlap, a trained map is densest) and the weighted centroid, the centre is
        the per-coordinate median of the three; None keeps the meeting point alone. Each fails
        differently on a trained model's maps (a leaf missed or fused skews the meeting point;
        a bright leaf pulls the peak; an uneven rosette, the centroid). Edge model at step
        1600, a fresh synthetic set (lib-test, image seed 3000, 60 images, 418 plants found):
        meeting point alone p50 / p95 14.8 / 77.9 px, peak 11.0 / 104, centroid 23.2 / 55.6,
        median always 13.0 / 51.4, this rule (15 px) 13.3 / 51.4. σ 8 px ≈ a leaf's width.
    centre_agree_px: 15.0 — see centre_peak_sigma_px; on clean maps the three agree within a few
        px and the exact meeting point stands (p95 was the same for 10-20 px).
    max_map_side_px: 80 — a map whose longer side is longer is reduced (cv2.INTER_AREA, the mean
        over each reduced pixel's footprint, so no aliasing) to this longer side, decoded with
        the parameters above scaled to it, and mapped back to frame px; None decodes at box
        resolution. The map holds no more detail than its 28×28 RoI cells: at 80 px a 300 px
        box keeps 2.9 px a cell and the NSPM's σ = 12 px stays >= 3.2 px, a ridge that NMS and
        the sub-pixel fit still resolve. In benchmarks/bench_decoder.py (200 plants a set, this
        2-core CPU) caps of 64-128 px all kept the centre error within ~0.2 px (p50) of box
        resolution; 80 px decoded a 10-plant frame in ~23 ms against ~55-65 ms at box
        resolution, and is the smallest cap that keeps σ >= 3 px for 300 px boxes; 64 px was
        ~10 % faster but failed tests/edge/test_skeleton*.py's known skeletons (C_s < 0.95).
    """

    close_kernel_px: int = 5
    blur_sigma_px: float = 2.0
    threshold: float = 0.3
    orientation_sigma_px: float = 3.0
    min_curvature: float = 1e-3
    min_component_px: int = 10
    leaf_separation_deg: float = 15.0
    centre_disk_px: float = 10.0
    min_leaf_px: int = 6
    core_prior_weight: float = 0.002
    min_line_spread: float = 0.03
    centre_margin_px: float = 16.0
    nspm_sigma_px: float | None = None
    centre_peak_sigma_px: float | None = 8.0
    centre_agree_px: float = 15.0
    max_map_side_px: int | None = DEFAULT_MAX_MAP_SIDE_PX

    def __post_init__(self) -> None:
        checks = {
            "close_kernel_px": self.close_kernel_px >= 1,
            "blur_sigma_px": self.blur_sigma_px >= 0,
            "threshold": 0.0 < self.threshold < 1.0,
            "min_curvature": self.min_curvature >= 0,
            "orientation_sigma_px": self.orientation_sigma_px > 0,
            "min_component_px": self.min_component_px >= 1,
            "leaf_separation_deg": 2.0 <= self.leaf_separation_deg <= 90.0,
            "centre_disk_px": self.centre_disk_px >= 0,
            "min_leaf_px": self.min_leaf_px >= 2,
            "core_prior_weight": self.core_prior_weight >= 0,
            "min_line_spread": 0.0 <= self.min_line_spread < 1.0,
            "centre_margin_px": self.centre_margin_px >= 0,
            "nspm_sigma_px": self.nspm_sigma_px is None or self.nspm_sigma_px > 0,
            "centre_peak_sigma_px": self.centre_peak_sigma_px is None or self.centre_peak_sigma_px > 0,
            "centre_agree_px": self.centre_agree_px >= 0,
            "max_map_side_px": self.max_map_side_px is None or self.max_map_side_px >= 16,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"DecoderParams.{name}: out of range, got {getattr(self, name)!r}")


@dataclass(frozen=True, kw_only=True)
class DecodedPlant:
    """One decoded plant, paper III-B.4.

    skeleton_mask: bool [h, w] S_o over the input map (map coordinates; see ``offset_uv_px``).
    segments_px: float32 [K, 4] leaf segments (u1, v1, u2, v2) in frame px, inner end first.
    centre_px: (u, v) frame px, or None when nothing was decoded (centre_method "none"); the
        model's centre-head centre where it has one (centre_method "head"), or halfway between
        the two (centre_method "mean": edge.targets.spray_point_px).
    mean_prob: mean input probability over the skeleton pixels (0 for an empty skeleton).
    score: the detector's score for the instance, when the caller gave one.
    """

    skeleton_mask: BoolArray
    segments_px: FloatArray
    centre_px: tuple[float, float] | None
    centre_method: CentreMethod
    offset_uv_px: tuple[int, int] = (0, 0)
    mean_prob: float = 0.0
    score: float | None = None
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def skeleton_uv_px(self) -> FloatArray:
        """S_o as float32 [N, 2] pixel centres (u, v) in frame px."""
        rows, cols = np.nonzero(self.skeleton_mask)
        return np.stack(
            [cols + 0.5 + self.offset_uv_px[0], rows + 0.5 + self.offset_uv_px[1]], axis=1
        ).astype(np.float32)

    @property
    def n_leaves(self) -> int:
        return int(len(self.segments_px))
