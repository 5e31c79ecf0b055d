"""Appearance randomisation of synthetic images (issue 16), beyond the paper's value scaling.

The paper's recombination (III-A.4) varies only θ, t and the HSV value. A detector trained on
that learns the library's look: on scenes where the leaves are as dark and as green as the turf,
under cast shadows, blur or another exposure, its recall falls (0.93 → 0.64 measured). Each
effect here is a range drawn per plant or per image from the image's own generator, so a
dataset stays reproducible from its seed, and the drawn values are stored in the label file.

Per plant (on the template, before it is pasted):

- leaf colour: a hue shift and saturation / value scales; a share of plants is recoloured to
  the median hue, saturation and value of the turf under it (``turf_like_share``), so colour
  alone cannot separate them;
- specular highlights: small bright spots on the leaves (sun glint on a waxy leaf);
- scale: the camera height 0.4-0.6 m about the nominal 0.5 m (``scale``);
- turf blades drawn over the leaves, in colours picked from the turf around the plant. The
  plant's mask keeps the pixels under a blade (a labeller outlines the plant, not the blades).

Per image (after all plants are pasted):

- soft cast shadows (large blobs of low-frequency noise, darker and bluer inside);
- global gain and white balance (red and blue gains against green);
- motion blur along the travel direction (image v) for a cart speed and exposure time, at the
  nominal camera's ground sampling (919 px focal length at 0.5 m: 1838 px/m);
- defocus (Gaussian), sensor noise (Gaussian, σ in 8-bit levels) and JPEG quality (at write).

``AppearanceParams()`` is "off" (the paper's images); :data:`PRESETS` holds the training ranges
(``randomised``) and the held-out ranges at and beyond their edges (``hard``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from train.materials.library import Template

U8Image = npt.NDArray[np.uint8]
Range = tuple[float, float]

NOMINAL_PX_PER_M = 1838.0
"""Ground sampling of the nominal camera (calib.model.default_camera: f = 919 px at 0.5 m)."""


@dataclass(frozen=True)
class AppearanceParams:
    """Ranges drawn uniformly per plant or per image; a range (a, a) is the constant a."""

    turf_like_share: float = 0.0
    """Share of plants recoloured to the turf's own median hue, saturation and value."""
    leaf_hue_shift: Range = (0.0, 0.0)
    """OpenCV hue units (2° each), added to every leaf pixel; negative = yellower."""
    leaf_saturation_scale: Range = (1.0, 1.0)
    leaf_value_scale: Range = (1.0, 1.0)
    specular_share: float = 0.0
    """Share of plants with sun glints."""
    scale: Range = (1.0, 1.0)
    """Plant size factor (0.5 m / camera height)."""
    blades_per_plant: Range = (0.0, 0.0)
    cast_shadow_share: float = 0.0
    """Share of images with cast shadows."""
    cast_shadow_darkening: Range = (0.35, 0.6)
    """Fraction of light removed inside a shadow."""
    cast_shadow_cover: Range = (0.15, 0.45)
    """Share of the image inside shadows."""
    gain: Range = (1.0, 1.0)
    white_balance: Range = (1.0, 1.0)
    """Red and blue gains (each drawn) against green."""
    speed_mps: Range = (0.0, 0.0)
    exposure_ms: float = 1.5
    defocus_sigma_px: Range = (0.0, 0.0)
    noise_sigma: Range = (0.0, 0.0)
    jpeg_quality: tuple[int, int] = (92, 92)
    cluster_share: float = 0.0
    """Share of plants placed touching an earlier one (0.4-0.9 of its radius away)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                lo, hi = v
                if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                    raise ValueError(f"appearance.{f.name}: must be a range (low, high), got {v}")
            elif not math.isfinite(float(v)):
                raise ValueError(f"appearance.{f.name}: must be finite, got {v}")
        for key in ("turf_like_share", "specular_share", "cast_shadow_share", "cluster_share"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ValueError(f"appearance.{key}: a share in [0, 1], got {getattr(self, key)}")
        positive = ("leaf_saturation_scale", "leaf_value_scale", "scale", "gain", "white_balance")
        for key in positive:
            if getattr(self, key)[0] <= 0:
                raise ValueError(f"appearance.{key}: must be > 0, got {getattr(self, key)}")
        lo_q, hi_q = self.jpeg_quality
        if not 1 <= lo_q <= hi_q <= 100:
            raise ValueError(f"appearance.jpeg_quality: within 1-100, got {self.jpeg_quality}")
        if min(*self.blades_per_plant, *self.speed_mps, *self.defocus_sigma_px, *self.noise_sigma) < 0:
            raise ValueError("appearance: blades, speed, defocus and noise must be >= 0")
        if not (self.cast_shadow_darkening[0] >= 0 and self.cast_shadow_darkening[1] < 1):
            raise ValueError(f"appearance.cast_shadow_darkening: in [0, 1), got {self.cast_shadow_darkening}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_mapping(cls, doc: Mapping[str, Any], where: str = "appearance") -> AppearanceParams:
        """From a TOML / JSON table; unknown keys and wrong types name the key."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(doc) - set(known))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
        values: dict[str, Any] = {}
        for key, v in doc.items():
            default = getattr(cls(), key)
            if isinstance(default, tuple):
                if not (isinstance(v, (list, tuple)) and len(v) == 2):
                    raise ValueError(f"{where}.{key}: a [low, high] pair, got {v!r}")
                kind = int if key == "jpeg_quality" else float
                values[key] = (kind(v[0]), kind(v[1]))
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ValueError(f"{where}.{key}: a number, got {v!r}")
                values[key] = float(v)
        return replace(cls(), **values)


PRESETS: dict[str, AppearanceParams] = {
    "paper": AppearanceParams(),
    "randomised": AppearanceParams(
        turf_like_share=0.35,
        leaf_hue_shift=(-8.0, 8.0),
        leaf_saturation_scale=(0.6, 1.3),
        leaf_value_scale=(0.55, 1.15),
        specular_share=0.3,
        scale=(0.8, 1.25),
        blades_per_plant=(0.0, 14.0),
        cast_shadow_share=0.4,
        cast_shadow_darkening=(0.3, 0.6),
        cast_shadow_cover=(0.1, 0.45),
        gain=(0.65, 1.3),
        white_balance=(0.85, 1.15),
        speed_mps=(0.0, 2.0),
        exposure_ms=1.5,
        defocus_sigma_px=(0.0, 1.5),
        noise_sigma=(0.0, 6.0),
        jpeg_quality=(60, 95),
        cluster_share=0.25,
    ),
    "hard": AppearanceParams(
        turf_like_share=0.6,
        leaf_hue_shift=(-12.0, 12.0),
        leaf_saturation_scale=(0.5, 1.4),
        leaf_value_scale=(0.45, 1.2),
        specular_share=0.5,
        scale=(0.75, 1.35),
        blades_per_plant=(6.0, 24.0),
        cast_shadow_share=0.8,
        cast_shadow_darkening=(0.4, 0.7),
        cast_shadow_cover=(0.2, 0.6),
        gain=(0.55, 1.45),
        white_balance=(0.8, 1.2),
        speed_mps=(1.0, 2.5),
        exposure_ms=1.5,
        defocus_sigma_px=(0.5, 2.0),
        noise_sigma=(3.0, 9.0),
        jpeg_quality=(45, 75),
        cluster_share=0.4,
    ),
}
"""``randomised``: what the v2 model trains on. ``hard``: held-out scenes at and past its edges."""


def draw(rng: np.random.Generator, r: Range) -> float:
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


# --- per plant -------------------------------------------------------------------------------


def turf_hsv(background: U8Image) -> tuple[float, float, float]:
    """Median (H, S, V) of the turf, OpenCV units, from a subsample of ``background``."""
    sub = np.ascontiguousarray(background[::8, ::8])
    hsv = cv2.cvtColor(sub, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(np.float32)
    return float(np.median(hsv[:, 0])), float(np.median(hsv[:, 1])), float(np.median(hsv[:, 2]))


def recolour_template(
    template: Template,
    rng: np.random.Generator,
    params: AppearanceParams,
    turf: tuple[float, float, float],
) -> tuple[Template, dict[str, Any]]:
    """A copy of ``template`` with its leaves recoloured (and glints); the drawn values."""
    rgba = template.rgba
    leaf = rgba[:, :, 3] > 127
    if not leaf.any():
        return template, {}
    hsv = cv2.cvtColor(np.ascontiguousarray(rgba[:, :, :3]), cv2.COLOR_RGB2HSV).astype(np.float32)
    turf_like = bool(rng.random() < params.turf_like_share)
    if turf_like:
        med = np.median(hsv[leaf], axis=0)
        dh = turf[0] - float(med[0]) + float(rng.uniform(-3, 3))
        ds = turf[1] / max(float(med[1]), 1.0) * float(rng.uniform(0.85, 1.15))
        dv = turf[2] / max(float(med[2]), 1.0) * float(rng.uniform(0.85, 1.2))
    else:
        dh = draw(rng, params.leaf_hue_shift)
        ds = draw(rng, params.leaf_saturation_scale)
        dv = draw(rng, params.leaf_value_scale)
    out = rgba.copy()
    if (dh, ds, dv) != (0.0, 1.0, 1.0):
        hsv[..., 0] = np.mod(hsv[..., 0] + dh, 180.0)
        hsv[..., 1] = np.clip(hsv[..., 1] * ds, 0, 255)
        hsv[..., 2] = np.clip(hsv[..., 2] * dv, 0, 255)
        out[:, :, :3] = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
    glints = 0
    if rng.random() < params.specular_share:
        ys, xs = np.nonzero(leaf)
        glints = int(rng.integers(2, 9))
        spot = np.zeros(leaf.shape, np.float32)
        for k in rng.integers(0, len(ys), glints):
            axes = (int(rng.integers(2, 7)), int(rng.integers(1, 3)))
            cv2.ellipse(spot, (int(xs[k]), int(ys[k])), axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
        spot = cv2.GaussianBlur(spot, (0, 0), 1.2) * leaf * float(rng.uniform(0.4, 0.8))
        rgb = out[:, :, :3].astype(np.float32)
        rgb += spot[..., None] * (np.array([245.0, 250.0, 235.0]) - rgb)
        out[:, :, :3] = np.clip(rgb, 0, 255).astype(np.uint8)
    drawn = {"turf_like": turf_like, "hue_shift": round(dh, 2), "sat": round(ds, 3), "val": round(dv, 3)}
    if glints:
        drawn["glints"] = glints
    return replace(template, rgba=out), drawn


def draw_blades(
    canvas: U8Image,
    mask: npt.NDArray[np.bool_],
    region: tuple[int, int, int, int],
    n: int,
    rng: np.random.Generator,
) -> None:
    """``n`` turf blades over the plant's leaves (in place): thin strokes in the colours of the
    turf just outside the plant, each crossing a leaf pixel."""
    x0, y0, x1, y1 = region
    sub = mask[y0:y1, x0:x1]
    if n <= 0 or not sub.any():
        return
    ring = cv2.dilate(sub.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool) & ~sub
    turf = canvas[y0:y1, x0:x1][ring] if ring.any() else canvas[y0:y1, x0:x1].reshape(-1, 3)
    ys, xs = np.nonzero(sub)
    picks = rng.integers(0, len(ys), n)
    for k in picks:
        colour = turf[int(rng.integers(len(turf)))].astype(float) * rng.uniform(0.9, 1.25)
        ang = rng.uniform(0, math.pi)
        half = rng.uniform(6, 20)
        cx, cy = x0 + xs[k], y0 + ys[k]
        p1 = (int(cx - half * math.cos(ang)), int(cy - half * math.sin(ang)))
        p2 = (int(cx + half * math.cos(ang)), int(cy + half * math.sin(ang)))
        cv2.line(
            canvas,
            p1,
            p2,
            tuple(float(c) for c in np.clip(colour, 0, 255)),
            int(rng.choice([1, 2, 2, 3])),
            cv2.LINE_AA,
        )


# --- per image -------------------------------------------------------------------------------


def cast_shadows(rgb: U8Image, rng: np.random.Generator, darkening: float, cover: float) -> U8Image:
    """Soft shadows over about ``cover`` of the image: light reduced by ``darkening`` inside,
    a little bluer (sky light fills shade), edges ~2 % of the image wide."""
    h, w = rgb.shape[:2]
    noise = rng.normal(0, 1, (max(h // 32, 4), max(w // 32, 4))).astype(np.float32)
    small = np.asarray(cv2.GaussianBlur(noise, (0, 0), float(rng.uniform(1.5, 3.5))), np.float32)
    level = float(np.quantile(small, 1.0 - cover))
    soft = 1.0 / (1.0 + np.exp(-(small - level) / max(float(small.std()) * 0.15, 1e-6)))
    shade = cv2.resize(soft, (w, h), interpolation=cv2.INTER_LINEAR)
    tint = np.array([1.0, 1.0, 1.0], np.float32) - darkening * np.array([1.05, 1.0, 0.85], np.float32)
    factor = 1.0 - shade[..., None] * (1.0 - np.clip(tint, 0.05, 1.0))[None, None, :]
    return np.clip(rgb.astype(np.float32) * factor + 0.5, 0, 255).astype(np.uint8)


def motion_blur(rgb: U8Image, length_px: float) -> U8Image:
    """A box blur of ``length_px`` along image v (the cart's travel direction)."""
    n = int(round(length_px))
    if n < 2:
        return rgb
    kernel = np.full((n, 1), 1.0 / n, np.float32)
    return np.asarray(cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REFLECT), np.uint8)


def camera_effects(
    rgb: U8Image, rng: np.random.Generator, params: AppearanceParams
) -> tuple[U8Image, dict[str, Any]]:
    """Shadows, gain, white balance, motion blur, defocus and noise over a whole image."""
    drawn: dict[str, Any] = {}
    out = rgb
    if rng.random() < params.cast_shadow_share:
        dark = draw(rng, params.cast_shadow_darkening)
        cover = draw(rng, params.cast_shadow_cover)
        out = cast_shadows(out, rng, dark, cover)
        drawn.update(shadow_darkening=round(dark, 3), shadow_cover=round(cover, 3))
    gain = draw(rng, params.gain)
    wb_r, wb_b = draw(rng, params.white_balance), draw(rng, params.white_balance)
    if (gain, wb_r, wb_b) != (1.0, 1.0, 1.0):
        lut = np.stack(
            [np.clip(np.arange(256) * gain * g + 0.5, 0, 255) for g in (wb_r, 1.0, wb_b)], axis=1
        ).astype(np.uint8)
        out = np.dstack([cv2.LUT(np.ascontiguousarray(out[:, :, c]), lut[:, c]) for c in range(3)])
        drawn.update(gain=round(gain, 3), wb_r=round(wb_r, 3), wb_b=round(wb_b, 3))
    speed = draw(rng, params.speed_mps)
    blur_px = speed * params.exposure_ms * 1e-3 * NOMINAL_PX_PER_M
    if blur_px >= 2:
        out = motion_blur(out, blur_px)
        drawn.update(speed_mps=round(speed, 2), motion_blur_px=round(blur_px, 1))
    sigma = draw(rng, params.defocus_sigma_px)
    if sigma > 0.3:
        out = np.asarray(cv2.GaussianBlur(out, (0, 0), sigma), np.uint8)
        drawn["defocus_sigma_px"] = round(sigma, 2)
    noise = draw(rng, params.noise_sigma)
    if noise > 0.5:
        n = (rng.standard_normal(out.shape, dtype=np.float32) * noise).astype(np.int16)
        out = np.clip(out.astype(np.int16) + n, 0, 255).astype(np.uint8)
        drawn["noise_sigma"] = round(noise, 2)
    lo_q, hi_q = params.jpeg_quality
    drawn["jpeg_quality"] = int(rng.integers(lo_q, hi_q + 1))
    return np.ascontiguousarray(out), drawn


def load_appearance(spec: str) -> AppearanceParams | None:
    """A preset name (:data:`PRESETS`) or a TOML file whose ``[appearance]`` table sets the ranges,
    starting from ``preset = "NAME"`` (a built-in preset) or ``preset = "other.toml"`` (another
    such file, relative to this one: say only what differs); "paper" gives None (nothing drawn)."""
    if spec in PRESETS:
        return None if spec == "paper" else PRESETS[spec]
    return _appearance_file(Path(spec), ())


def _appearance_file(path: Path, chain: tuple[Path, ...]) -> AppearanceParams:
    """The ranges of one appearance TOML over those of its ``preset`` (a preset or a file); a bad
    key is named in the file that holds it."""
    import tomllib

    if not path.is_file():
        where = f"{chain[-1]}: appearance.preset" if chain else "--appearance"
        raise ValueError(f"{where}: {str(path)!r} is neither a preset {sorted(PRESETS)} nor a TOML file")
    if path.resolve() in chain:
        loop = " -> ".join(str(c) for c in (*chain, path.resolve()))
        raise ValueError(f"{chain[-1]}: appearance.preset goes round in a circle: {loop}")
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: not a readable TOML file: {exc}") from exc
    table = dict(doc.get("appearance", {}))
    base = table.pop("preset", "paper")
    if not isinstance(base, str):
        raise ValueError(f"{path}: appearance.preset must be a preset name or a .toml file, got {base!r}")
    if base in PRESETS:
        start = PRESETS[base].to_dict()
    elif base.endswith(".toml"):
        start = _appearance_file(path.parent / base, (*chain, path.resolve())).to_dict()
    else:
        raise ValueError(
            f"{path}: appearance.preset must be one of {sorted(PRESETS)} or a .toml file, got {base!r}"
        )
    start.update(table)
    return AppearanceParams.from_mapping(start, where=f"{path}: appearance")
