"""Recombination of nutsedge templates and background (paper III-A.4).

A random subset of templates (its size uniform in a range) is pasted onto a synthesised
background. Each template's pixels go through the paper's homogeneous transform

    [[cos θ,  sin θ, t_x],
     [-sin θ, cos θ, t_y],
     [0,      0,     1 ]]

about the template's centre, θ uniform in [0, 2π), (t_x, t_y) uniform within the image (the
plant's centre lands inside the image). Polygon, mask and skeleton go through the same matrix.
Plants cut by the border are clipped consistently: the mask is cropped, the box is the clipped
extent of the transformed polygon, skeleton segments are clipped to the image. A plant pasted
later hides the one below it: the lower plant's (visible) mask loses those pixels and records
``occluded_fraction``. Finally the whole image's HSV value is scaled uniformly in [0.8, 1.2].

Beyond the paper (issue 16), ``appearance`` (:mod:`train.synth.appearance`) scales the matrix by
a plant size factor s (the rotation block becomes s·R), places a share of plants touching an
earlier one, recolours each template before it is pasted, draws turf blades over it, and ends
with shadows, exposure and camera effects; its defaults change nothing.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from train.materials.library import Template
from train.synth.appearance import (
    AppearanceParams,
    camera_effects,
    draw,
    draw_blades,
    recolour_template,
    turf_hsv,
)

U8Image = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class RecombineParams:
    """Settings of III-A.4; the defaults are the paper's (density 5-10 plants per megapixel)."""

    density_per_mpx: tuple[float, float] = (5.0, 10.0)
    value_scale: tuple[float, float] = (0.8, 1.2)
    shadow_strength: float = 0.25
    """Darkening of the turf right under a plant's leaves (a soft contact shadow), 0 = none."""

    def __post_init__(self) -> None:
        lo, hi = self.density_per_mpx
        if not 0 <= lo <= hi:
            raise ValueError(f"density_per_mpx must satisfy 0 <= low <= high, got {self.density_per_mpx}")
        vlo, vhi = self.value_scale
        if not 0 < vlo <= vhi:
            raise ValueError(f"value_scale must satisfy 0 < low <= high, got {self.value_scale}")


@dataclass(frozen=True)
class Placement:
    """Where one template goes: θ of the paper's matrix and its centre's image position."""

    template_index: int
    theta_rad: float
    center_px: tuple[float, float]
    scale: float = 1.0
    """Size factor s of the plant (1 = the template's own size)."""


@dataclass(frozen=True)
class PastedPlant:
    """One plant in a synthetic image, in image pixels."""

    template_id: str
    mask: npt.NDArray[np.bool_]
    """Visible pixels (after later plants hid some), bool [H, W]."""
    full_area_px: int
    box_xyxy_px: tuple[float, float, float, float]
    """Extent of the transformed polygon T, clipped to the image (eq. (2))."""
    polygon_px: npt.NDArray[np.float32]
    skeleton_px: npt.NDArray[np.float32]
    """Segments clipped to the image, [K, 4]."""
    center_px: tuple[float, float]
    theta_rad: float

    @property
    def occluded_fraction(self) -> float:
        return 1.0 - float(self.mask.sum()) / max(self.full_area_px, 1)


@dataclass(frozen=True)
class SyntheticImage:
    rgb: U8Image
    plants: tuple[PastedPlant, ...]
    value_scale: float
    appearance: dict[str, object] = dataclasses.field(default_factory=dict)
    """What :mod:`train.synth.appearance` drew for this image (and ``plants``: per plant)."""
    jpeg_quality: int | None = None
    """The quality this image should be written at (None: the dataset's own)."""


def paper_matrix(
    theta_rad: float, t_xy: tuple[float, float], centre_uv: tuple[float, float], scale: float = 1.0
) -> npt.NDArray[np.float64]:
    """2×3 affine: rotate by the paper's matrix (times ``scale``) about the template centre, then
    put it at t."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    rot = scale * np.array([[c, s], [-s, c]])
    t = np.asarray(t_xy, np.float64) - rot @ np.asarray(centre_uv, np.float64)
    return np.hstack([rot, t[:, None]])


def transform_points(
    points_uv: npt.NDArray[np.floating], matrix: npt.NDArray[np.float64]
) -> npt.NDArray[np.float32]:
    """Apply a 2×3 affine to [N, 2] points (continuous pixel coordinates)."""
    pts = np.asarray(points_uv, np.float64).reshape(-1, 2)
    return (pts @ matrix[:, :2].T + matrix[:, 2]).astype(np.float32)


def clip_segments(segments_px: npt.NDArray[np.floating], width: int, height: int) -> npt.NDArray[np.float32]:
    """Liang-Barsky clip of [K, 4] segments to [0, width] × [0, height]; outside ones dropped."""
    out = []
    for u1, v1, u2, v2 in np.asarray(segments_px, np.float64).reshape(-1, 4):
        du, dv = u2 - u1, v2 - v1
        t0, t1 = 0.0, 1.0
        ok = True
        for p, q in ((-du, u1), (du, width - u1), (-dv, v1), (dv, height - v1)):
            if abs(p) < 1e-12:
                if q < 0:
                    ok = False
                    break
                continue
            r = q / p
            if p < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                ok = False
                break
        if ok and (t1 - t0) * math.hypot(du, dv) > 1e-6:
            out.append([u1 + t0 * du, v1 + t0 * dv, u1 + t1 * du, v1 + t1 * dv])
    return np.asarray(out, np.float32).reshape(-1, 4)


def clip_polygon(polygon_px: npt.NDArray[np.floating], width: int, height: int) -> npt.NDArray[np.float32]:
    """Sutherland-Hodgman clip of a (possibly concave) polygon [P, 2] to [0, width] × [0, height].

    The extent of the result is the extent of polygon ∩ image, which is what the box of a plant
    cut by the border must be (clipping the vertices one by one would overstate it).
    """
    pts = np.asarray(polygon_px, np.float64).reshape(-1, 2)
    for axis, limit, keep_below in (
        (0, 0.0, False),
        (0, float(width), True),
        (1, 0.0, False),
        (1, float(height), True),
    ):
        if len(pts) == 0:
            break
        out = []
        prev = pts[-1]
        for cur in pts:
            cur_in = cur[axis] <= limit if keep_below else cur[axis] >= limit
            prev_in = prev[axis] <= limit if keep_below else prev[axis] >= limit
            if cur_in != prev_in:
                t = (limit - prev[axis]) / (cur[axis] - prev[axis])
                out.append(prev + t * (cur - prev))
            if cur_in:
                out.append(cur)
            prev = cur
        pts = np.asarray(out, np.float64).reshape(-1, 2)
    return pts.astype(np.float32)


def scale_value(rgb: U8Image, factor: float) -> U8Image:
    """Scale the HSV value channel by ``factor`` (III-A.4's brightness augmentation)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    v = hsv[:, :, 2].astype(np.float32) * factor
    hsv[:, :, 2] = np.clip(v, 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), dtype=np.uint8)


def plant_count(
    rng: np.random.Generator, shape_hw: tuple[int, int], density_per_mpx: tuple[float, float]
) -> int:
    """Subset size: uniform integer in the density range scaled to the image's megapixels."""
    mpx = shape_hw[0] * shape_hw[1] / 1e6
    lo = int(math.floor(density_per_mpx[0] * mpx + 0.5))
    hi = int(math.floor(density_per_mpx[1] * mpx + 0.5))
    return int(rng.integers(lo, max(hi, lo) + 1))


def paste_template(
    canvas: U8Image, template: Template, matrix: npt.NDArray[np.float64], *, shadow_strength: float = 0.25
) -> tuple[tuple[int, int, int, int], npt.NDArray[np.float32]] | None:
    """Alpha-composite ``template`` into ``canvas`` (RGB uint8, in place) through ``matrix``.

    Only the plant's region is warped. Returns the region (x0, y0, x1, y1) and the warped alpha
    in [0, 1] over it, or None when the plant falls outside the canvas. ``shadow_strength``
    darkens the turf right around the leaves (a soft contact shadow).
    """
    h, w = canvas.shape[:2]
    th, tw = template.rgba.shape[:2]
    corners = transform_points(np.array([[0, 0], [tw, 0], [tw, th], [0, th]], np.float64), matrix)
    x0 = max(int(math.floor(corners[:, 0].min())), 0)
    y0 = max(int(math.floor(corners[:, 1].min())), 0)
    x1 = min(int(math.ceil(corners[:, 0].max())), w)
    y1 = min(int(math.ceil(corners[:, 1].max())), h)
    if x1 <= x0 or y1 <= y0:
        return None
    # The affine maps continuous coordinates (pixel centres at +0.5); OpenCV's warp maps pixel
    # indices: conjugate with the half-pixel shift, and move the origin to the region.
    shift = np.array([[1, 0, -x0 - 0.5], [0, 1, -y0 - 0.5], [0, 0, 1]], np.float64)
    pre = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]], np.float64)
    local = (shift @ np.vstack([matrix, [0, 0, 1]]) @ pre)[:2]
    warped = cv2.warpAffine(
        template.rgba,
        local,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    ).astype(np.float32)
    alpha = warped[:, :, 3] / 255.0
    region = canvas[y0:y1, x0:x1].astype(np.float32)
    if shadow_strength > 0:
        shadow = cv2.GaussianBlur(alpha, (0, 0), 3.0)
        region *= (1.0 - shadow_strength * np.clip(shadow - alpha, 0, 1))[..., None]
    a = alpha[..., None]
    canvas[y0:y1, x0:x1] = np.clip(region * (1 - a) + warped[:, :, :3] * a + 0.5, 0, 255).astype(np.uint8)
    return (x0, y0, x1, y1), alpha


def _placements(
    rng: np.random.Generator,
    templates: Sequence[Template],
    shape_hw: tuple[int, int],
    n: int,
    appearance: AppearanceParams,
) -> list[Placement]:
    """III-A.4's draw of subset, θ and t; with ``appearance``, a size factor per plant and a
    share of plants put against an earlier one (touching and overlapping plants)."""
    h, w = shape_hw
    if n > 0 and not templates:
        raise ValueError("the material library has no nutsedge templates to paste")
    chosen = rng.choice(len(templates), size=n, replace=n > len(templates)) if n > 0 else np.zeros(0, int)
    out: list[Placement] = []
    for i in chosen:
        theta = float(rng.uniform(0.0, 2 * math.pi))
        centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        scale = draw(rng, appearance.scale)
        if appearance.cluster_share > 0 and out and rng.random() < appearance.cluster_share:
            near = out[int(rng.integers(len(out)))]
            th, tw = templates[near.template_index].rgba.shape[:2]
            radius = 0.5 * max(th, tw) * near.scale
            ang = rng.uniform(0, 2 * math.pi)
            dist = radius * rng.uniform(0.4, 0.9)
            centre = (
                float(np.clip(near.center_px[0] + dist * math.cos(ang), 0, w)),
                float(np.clip(near.center_px[1] + dist * math.sin(ang), 0, h)),
            )
        out.append(Placement(int(i), theta, centre, scale))
    return out


def recombine(
    background: U8Image,
    templates: Sequence[Template],
    rng: np.random.Generator,
    *,
    params: RecombineParams = RecombineParams(),
    n_plants: int | None = None,
    placements: Sequence[Placement] | None = None,
    appearance: AppearanceParams | None = None,
) -> SyntheticImage:
    """Paste a random subset of ``templates`` onto ``background`` (RGB uint8 [H, W, 3]).

    ``placements`` fixes which template goes where (tests, and fields with plants at known
    positions); otherwise the subset, θ and t are drawn as III-A.4 says. ``appearance`` adds
    the randomisation of :mod:`train.synth.appearance` (None: the paper's images only).
    """
    h, w = background.shape[:2]
    look = appearance if appearance is not None else AppearanceParams()
    if placements is None:
        n = plant_count(rng, (h, w), params.density_per_mpx) if n_plants is None else n_plants
        placements = _placements(rng, templates, (h, w), n, look)
    turf = turf_hsv(background) if appearance is not None else (0.0, 0.0, 0.0)
    canvas = background.copy()
    pasted: list[PastedPlant] = []
    plant_looks: list[dict[str, object]] = []
    for place in placements:
        if not 0 <= place.template_index < len(templates):
            raise ValueError(
                f"placement names template {place.template_index}, the library has {len(templates)}"
            )
        t = templates[place.template_index]
        drawn: dict[str, object] = {}
        if appearance is not None:
            t, drawn = recolour_template(t, rng, appearance, turf)
        theta, t_xy = place.theta_rad, place.center_px
        m = paper_matrix(theta, t_xy, t.center_px, place.scale)
        placed = paste_template(canvas, t, m, shadow_strength=params.shadow_strength)
        if placed is None:
            continue
        (x0, y0, x1, y1), alpha = placed
        full = np.zeros((h, w), bool)
        full[y0:y1, x0:x1] = alpha > 0.5
        poly = transform_points(t.polygon_px, m)
        inside = clip_polygon(poly, w, h)
        if len(inside) == 0:
            continue
        if appearance is not None:
            blades = int(round(draw(rng, appearance.blades_per_plant)))
            draw_blades(canvas, full, (x0, y0, x1, y1), blades, rng)
            drawn.update(scale=round(place.scale, 3), blades=blades)
        box = (
            float(inside[:, 0].min()),
            float(inside[:, 1].min()),
            float(inside[:, 0].max()),
            float(inside[:, 1].max()),
        )
        seg = t.skeleton_px.reshape(-1, 4)
        seg_img = (
            np.concatenate([transform_points(seg[:, :2], m), transform_points(seg[:, 2:], m)], axis=1)
            if len(seg)
            else np.zeros((0, 4), np.float32)
        )
        centre = transform_points(np.array([t.center_px]), m)[0]
        pasted.append(
            PastedPlant(
                template_id=t.template_id,
                mask=full,
                full_area_px=int(full.sum()),
                box_xyxy_px=box,
                polygon_px=poly,
                skeleton_px=clip_segments(seg_img, w, h),
                center_px=(float(centre[0]), float(centre[1])),
                theta_rad=theta,
            )
        )
        plant_looks.append(drawn)
    # Occlusion: a plant loses the pixels of every plant pasted after it.
    above = np.zeros((h, w), bool)
    plants: list[PastedPlant] = []
    for p in reversed(pasted):
        plants.append(dataclasses.replace(p, mask=p.mask & ~above))
        above |= p.mask
    plants.reverse()
    factor = float(rng.uniform(*params.value_scale))
    rgb = scale_value(canvas, factor)
    if appearance is None:
        return SyntheticImage(rgb=rgb, plants=tuple(plants), value_scale=factor)
    rgb, image_look = camera_effects(rgb, rng, appearance)
    quality = int(image_look.pop("jpeg_quality"))
    return SyntheticImage(
        rgb=rgb,
        plants=tuple(plants),
        value_scale=factor,
        appearance={**image_look, "plants": plant_looks},
        jpeg_quality=quality,
    )
