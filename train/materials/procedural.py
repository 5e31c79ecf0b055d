"""Procedural materials: rendered bermudagrass turf patches and nutsedge plants.

For demos, tests and the edge simulator when no real library exists. The scale is the paper's
camera: 0.5 m above the turf, 1200×800 px over ~0.6 × 0.4 m, i.e. ~2 px per mm.

- Bermudagrass (Cynodon dactylon), mown: dense, fine blades 1.5-3 mm wide (3-6 px) and
  1-2.5 cm long seen from above, deep green, several layers with the lower ones in shade.
- Nutsedge (Cyperus spp.): leaves in three ranks radiating from a centre, 4-9 mm wide
  (8-18 px), 3-10 cm visible (60-190 px), lighter glossy yellow-green with a pale midrib and a
  fold along it (one half catches the light, the other is in shade).

Every plant comes with its exact mask (alpha) and skeleton (one or two segments per leaf along
the midrib, from the centre the leaves radiate from), so the labels are exact. Deterministic by
seed: the same seed renders the same pixels.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from train.materials.library import Template, polygon_from_mask

U8Image = npt.NDArray[np.uint8]
PX_PER_MM = 2.0


def _smooth_noise(rng: np.random.Generator, h: int, w: int, scale_px: float) -> npt.NDArray[np.float32]:
    """Zero-mean, unit-std low-frequency noise with features of about ``scale_px``."""
    small_h, small_w = max(2, int(h / scale_px) + 2), max(2, int(w / scale_px) + 2)
    n = rng.standard_normal((small_h, small_w)).astype(np.float32)
    big = cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)
    return ((big - big.mean()) / (big.std() + 1e-6)).astype(np.float32)


def render_turf(h: int, w: int, rng: np.random.Generator, *, light: float = 1.0) -> U8Image:
    """A bermudagrass patch, RGB uint8 [h, w, 3]; ``light`` scales the overall brightness."""
    # Thatch and soil between the blades: dark olive-brown.
    base = np.empty((h, w, 3), np.float32)
    tint = _smooth_noise(rng, h, w, 60.0)
    base[..., 0] = 45 + 8 * tint
    base[..., 1] = 52 + 6 * tint
    base[..., 2] = 24 + 4 * tint
    canvas = np.clip(base, 0, 255).astype(np.uint8)
    # Mower stripes give a weak preferred blade direction.
    lean = rng.uniform(0, math.pi)
    n_layers = 4
    blades_per_layer = int(h * w / 45)
    for layer in range(n_layers):
        depth = layer / (n_layers - 1)  # 0 = bottom (shaded), 1 = top (lit)
        n = blades_per_layer
        xs = rng.uniform(-20, w + 20, n)
        ys = rng.uniform(-20, h + 20, n)
        ang = np.where(rng.random(n) < 0.35, lean + rng.normal(0, 0.35, n), rng.uniform(0, math.pi, n))
        length = rng.uniform(12, 40, n)
        width = rng.choice([2, 3, 3, 4], n)
        g = rng.uniform(85, 135, n) * (0.5 + 0.5 * depth)
        r = g * rng.uniform(0.45, 0.7, n)
        b = g * rng.uniform(0.25, 0.42, n)
        hi = rng.random(n) < 0.25
        x2 = xs + np.cos(ang) * length
        y2 = ys + np.sin(ang) * length
        for i in range(n):
            p1 = (int(xs[i]), int(ys[i]))
            p2 = (int(x2[i]), int(y2[i]))
            colour = (float(r[i]), float(g[i]), float(b[i]))
            cv2.line(canvas, p1, p2, colour, int(width[i]), cv2.LINE_AA)
            if hi[i]:  # a sheen along some blades
                cv2.line(
                    canvas, p1, p2, (float(r[i]) * 1.3, float(g[i]) * 1.25, float(b[i]) * 1.2), 1, cv2.LINE_AA
                )
    img = canvas.astype(np.float32)
    # Shade from neighbouring plants, clouds and uneven mowing: low-frequency brightness.
    shade = 1.0 + 0.13 * _smooth_noise(rng, h, w, 90.0) + 0.05 * _smooth_noise(rng, h, w, 25.0)
    img *= (shade * light)[..., None]
    img += rng.normal(0, 3.0, img.shape).astype(np.float32)  # sensor noise
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.6), dtype=np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _bezier(
    p0: npt.NDArray[np.float64], p1: npt.NDArray[np.float64], p2: npt.NDArray[np.float64], n: int
) -> npt.NDArray[np.float64]:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _leaf_geometry(
    rng: np.random.Generator, centre: npt.NDArray[np.float64], angle: float, length: float, width: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    """Midline points [n, 2] and outline polygon [2n, 2] of one leaf; returns its curvature too."""
    direction = np.array([math.cos(angle), math.sin(angle)])
    normal = np.array([-direction[1], direction[0]])
    base = centre + direction * rng.uniform(1.0, 5.0)
    tip = base + direction * length
    curvature = float(rng.uniform(-0.13, 0.13))
    ctrl = (base + tip) / 2 + normal * curvature * length
    n = 24
    mid = _bezier(base, ctrl, tip, n)
    t = np.linspace(0.0, 1.0, n)
    half_w = 0.5 * width * np.minimum(1.0, 0.5 + 3.0 * t) * (1.0 - t) ** 0.45
    tang = np.gradient(mid, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True) + 1e-9
    nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    left = mid + nrm * half_w[:, None]
    right = mid - nrm * half_w[:, None]
    outline = np.concatenate([left, right[::-1]], axis=0)
    return mid, outline, curvature


def render_nutsedge(rng: np.random.Generator, template_id: str, *, light: float = 1.0) -> Template:
    """One nutsedge plant as an RGBA template with its exact mask and skeleton."""
    n_leaves = int(rng.integers(3, 10))
    lengths = rng.uniform(60, 190, n_leaves)
    widths = rng.uniform(11, 20, n_leaves)
    half = int(lengths.max() + 24)
    size = 2 * half
    centre = np.array([half, half], dtype=np.float64)
    phase = rng.uniform(0, 2 * math.pi)
    # Three-ranked: leaves sit in three ranks ~120° apart; later leaves of a rank fan out.
    angles = np.array(
        [
            phase + (i % 3) * 2 * math.pi / 3 + rng.normal(0, 0.28) + (i // 3) * rng.normal(0, 0.3)
            for i in range(n_leaves)
        ]
    )
    light_dir = rng.uniform(0, 2 * math.pi)
    hue_g = rng.uniform(150, 195)
    colour = np.array(
        [hue_g * rng.uniform(0.68, 0.85), hue_g, hue_g * rng.uniform(0.25, 0.4)]
    )  # yellow-green
    rgb = np.zeros((size, size, 3), np.float32)
    alpha = np.zeros((size, size), np.float32)
    segments: list[list[float]] = []
    # Longest leaves are the oldest and lie lowest: draw them first.
    order = np.argsort(-lengths)
    for i in order:
        mid, outline, curvature = _leaf_geometry(
            rng, centre, float(angles[i]), float(lengths[i]), float(widths[i])
        )
        leaf = np.zeros((size, size), np.uint8)
        cv2.fillPoly(leaf, [np.round(outline * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
        a = leaf.astype(np.float32) / 255.0
        if not a.any():
            continue
        # Across-leaf coordinate from the distance to the leaf edge: 0 at the edge, 1 on the midrib.
        dist = cv2.distanceTransform((leaf > 0).astype(np.uint8), cv2.DIST_L2, 3)
        across = np.clip(dist / (0.5 * float(widths[i]) + 1e-3), 0.0, 1.0)
        # The fold along the midrib: the side facing the light is brighter (glossy).
        chord = mid[-1] - mid[0]
        ys, xs = np.mgrid[0:size, 0:size]
        side = np.sign(chord[0] * (ys - mid[0, 1]) - chord[1] * (xs - mid[0, 0]))
        facing = math.cos(float(angles[i]) + math.pi / 2 - light_dir)
        fold = 1.0 + 0.12 * side * facing
        gloss = 0.82 + 0.3 * across**0.7 + 0.18 * np.exp(-(((across - 0.55) / 0.12) ** 2)) * max(facing, 0.2)
        leaf_tint = colour * rng.uniform(0.9, 1.08) * light
        shade = (gloss * fold)[..., None] * leaf_tint[None, None, :]
        # Pale midrib, 1-2 px.
        midrib = np.zeros((size, size), np.uint8)
        cv2.polylines(midrib, [np.round(mid[:-2] * 16).astype(np.int32)], False, 255, 1, cv2.LINE_AA, shift=4)
        m = (midrib.astype(np.float32) / 255.0)[..., None] * 0.45
        shade = shade * (1 - m) + m * np.array([215.0, 225.0, 150.0]) * light
        # Upper leaves cast a thin shadow onto what lies below them.
        ring = cv2.GaussianBlur(a, (0, 0), 2.0)
        rgb *= (1.0 - 0.35 * np.clip(ring - a, 0, 1))[..., None]
        rgb = rgb * (1 - a[..., None]) + shade * a[..., None]
        alpha = np.maximum(alpha, a)
        # Skeleton: the midrib as one segment, or two where the leaf bends.
        if abs(curvature) > 0.06:
            k = len(mid) // 2
            segments.append([*mid[0], *mid[k]])
            segments.append([*mid[k], *mid[-1]])
        else:
            segments.append([*mid[0], *mid[-1]])
    # The sheath cluster at the centre, where the leaves meet.
    cv2.circle(
        rgb,
        (int(centre[0]), int(centre[1])),
        5,
        tuple(float(c) for c in colour * 0.85 * light),
        -1,
        cv2.LINE_AA,
    )
    cv2.circle(alpha, (int(centre[0]), int(centre[1])), 5, 1.0, -1, cv2.LINE_AA)
    rgb += rng.normal(0, 4.0, rgb.shape).astype(np.float32)
    mask = alpha > 0.5
    ys, xs = np.nonzero(mask)
    x0, y0 = max(int(xs.min()) - 3, 0), max(int(ys.min()) - 3, 0)
    x1, y1 = min(int(xs.max()) + 4, size), min(int(ys.max()) + 4, size)
    rgba = np.dstack([np.clip(rgb, 0, 255), np.clip(alpha * 255, 0, 255)]).astype(np.uint8)[y0:y1, x0:x1]
    # Pixel centres sit at +0.5 in the segment coordinates (train.synth.nspm).
    seg = np.asarray(segments, dtype=np.float32).reshape(-1, 4) - np.array([x0, y0, x0, y0], np.float32)
    crop_mask = rgba[:, :, 3] > 127
    poly = polygon_from_mask(crop_mask) + 0.5
    return Template(
        template_id=template_id,
        rgba=np.ascontiguousarray(rgba),
        polygon_px=poly.astype(np.float32),
        skeleton_px=seg,
        center_px=(float(centre[0] - x0), float(centre[1] - y0)),
        skeleton_source="procedural",
        source="procedural",
    )


def procedural_materials(
    *, n_templates: int, n_backgrounds: int, seed: int, patch_px: int = 320
) -> tuple[list[Template], list[U8Image]]:
    """A procedural library: ``n_templates`` plants and ``n_backgrounds`` turf patches.

    Lighting varies from patch to patch and plant to plant (×0.8-1.15) so the stratified
    sampling of III-A.1 and the HSV augmentation of III-A.4 have something to work on.
    """
    root = np.random.SeedSequence(seed)
    t_seeds, b_seeds = root.spawn(2)
    templates = []
    for i, s in enumerate(t_seeds.spawn(n_templates)):
        rng = np.random.default_rng(s)
        templates.append(render_nutsedge(rng, f"p{i:04d}", light=float(rng.uniform(0.8, 1.15))))
    backgrounds = []
    for s in b_seeds.spawn(n_backgrounds):
        rng = np.random.default_rng(s)
        backgrounds.append(render_turf(patch_px, patch_px, rng, light=float(rng.uniform(0.8, 1.15))))
    return templates, backgrounds
