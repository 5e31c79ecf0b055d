"""On-disk material library: nutsedge templates T and background patches (paper III-A.1, A.2).

Layout::

    LIB/manifest.json          {"format": "nutsedge-library", "version": 1, "templates": [...],
                                "backgrounds": [...], "sigma_px": σ fitted by eq. (3)'s half-normal}
    LIB/templates/<id>.png     RGBA crop; alpha > 127 is the mask M_s
    LIB/backgrounds/<id>.png   RGB turf patch with no nutsedge

Each template entry holds, in the crop's pixel coordinates: ``polygon_px`` (T, [[u, v], ...]),
``skeleton_px`` (S of eq. (1), [[u1, v1, u2, v2], ...]), ``box_xyxy_px`` (B_T of eq. (2), from T),
``center_px`` (where the leaves meet), ``skeleton_source`` ("labelled" | "derived" |
"procedural"), ``source`` (where it came from) and ``brightness`` (mean HSV value, 0-255).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

FORMAT = "nutsedge-library"
VERSION = 1
SKELETON_SOURCES = ("labelled", "derived", "procedural")

U8Image = npt.NDArray[np.uint8]


class LibraryError(ValueError):
    """A material library or an imported file is missing, malformed or inconsistent."""


def read_rgb(path: str | Path) -> U8Image:
    """Read an image file as RGB uint8 [H, W, 3]; a clear error when it is not an image."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise LibraryError(f"{path}: cannot be read as an image (missing, truncated or not an image file)")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def write_image(path: str | Path, rgb_or_rgba: U8Image, *, jpeg_quality: int = 95) -> None:
    """Write RGB or RGBA uint8 atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    code = cv2.COLOR_RGBA2BGRA if rgb_or_rgba.ndim == 3 and rgb_or_rgba.shape[2] == 4 else cv2.COLOR_RGB2BGR
    bgr = cv2.cvtColor(rgb_or_rgba, code)
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if path.suffix.lower() in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(path.suffix, bgr, params)
    if not ok:
        raise LibraryError(f"{path}: OpenCV could not encode a {path.suffix} image")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)


def brightness(rgb: U8Image, mask: npt.NDArray[np.bool_] | None = None) -> float:
    """Mean HSV value (0-255) of an image, or of the masked pixels: the lighting measure of III-A.1."""
    v = rgb.max(axis=2)
    if mask is not None:
        return float(v[mask].mean()) if mask.any() else 0.0
    return float(v.mean())


def box_from_polygon(polygon_px: npt.NDArray[np.floating]) -> tuple[float, float, float, float]:
    """B_T of eq. (2): (min u, min v, max u, max v) of the polygon's vertices."""
    poly = np.asarray(polygon_px, dtype=np.float64).reshape(-1, 2)
    if len(poly) == 0:
        raise LibraryError("an empty polygon has no box")
    return (
        float(poly[:, 0].min()),
        float(poly[:, 1].min()),
        float(poly[:, 0].max()),
        float(poly[:, 1].max()),
    )


@dataclass(frozen=True)
class Template:
    """One nutsedge template: an RGBA crop and its annotations in crop pixels."""

    template_id: str
    rgba: U8Image
    polygon_px: npt.NDArray[np.float32]
    skeleton_px: npt.NDArray[np.float32]
    center_px: tuple[float, float]
    skeleton_source: str
    source: str = ""

    def __post_init__(self) -> None:
        if self.rgba.ndim != 3 or self.rgba.shape[2] != 4 or self.rgba.dtype != np.uint8:
            raise LibraryError(f"template {self.template_id}: rgba must be uint8 [H, W, 4]")
        if self.skeleton_source not in SKELETON_SOURCES:
            raise LibraryError(
                f"template {self.template_id}: skeleton_source {self.skeleton_source!r} "
                f"is not one of {SKELETON_SOURCES}"
            )

    @property
    def mask(self) -> npt.NDArray[np.bool_]:
        """M_s: the template's nutsedge pixels."""
        return np.asarray(self.rgba[:, :, 3] > 127)

    @property
    def box_xyxy_px(self) -> tuple[float, float, float, float]:
        return box_from_polygon(self.polygon_px)

    @property
    def brightness(self) -> float:
        return brightness(self.rgba[:, :, :3], self.mask)


@dataclass(frozen=True)
class Library:
    templates: tuple[Template, ...]
    backgrounds: tuple[U8Image, ...]
    background_ids: tuple[str, ...] = ()
    sigma_px: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def _template_entry(t: Template) -> dict[str, Any]:
    return {
        "id": t.template_id,
        "file": f"templates/{t.template_id}.png",
        "polygon_px": np.round(t.polygon_px, 2).tolist(),
        "skeleton_px": np.round(t.skeleton_px, 2).tolist(),
        "box_xyxy_px": [round(c, 2) for c in t.box_xyxy_px],
        "center_px": [round(t.center_px[0], 2), round(t.center_px[1], 2)],
        "skeleton_source": t.skeleton_source,
        "source": t.source,
        "brightness": round(t.brightness, 1),
    }


def save_library(
    lib_dir: str | Path,
    templates: Sequence[Template],
    backgrounds: Sequence[U8Image],
    *,
    background_ids: Sequence[str] | None = None,
    sigma_px: float | None = None,
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write a library folder (images first, the manifest last and atomically)."""
    root = Path(lib_dir)
    ids = (
        list(background_ids) if background_ids is not None else [f"b{i:04d}" for i in range(len(backgrounds))]
    )
    if len(ids) != len(backgrounds):
        raise LibraryError(f"{len(backgrounds)} backgrounds but {len(ids)} background ids")
    seen: set[str] = set()
    for t in templates:
        if t.template_id in seen:
            raise LibraryError(f"duplicate template id {t.template_id!r}")
        seen.add(t.template_id)
        write_image(root / "templates" / f"{t.template_id}.png", t.rgba)
    for bid, bg in zip(ids, backgrounds, strict=True):
        write_image(root / "backgrounds" / f"{bid}.png", bg)
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "sigma_px": sigma_px,
        "meta": meta or {},
        "templates": [_template_entry(t) for t in templates],
        "backgrounds": [{"id": bid, "file": f"backgrounds/{bid}.png"} for bid in ids],
    }
    tmp = root / ".manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, root / "manifest.json")
    return root / "manifest.json"


def _read_png_rgba(path: Path) -> U8Image:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 3 or img.shape[2] != 4:
        raise LibraryError(f"{path}: not an RGBA PNG (the template's alpha channel is its mask)")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA), dtype=np.uint8)


def load_library(lib_dir: str | Path) -> Library:
    """Read a library folder; every problem names the file and the entry at fault."""
    root = Path(lib_dir)
    man_path = root / "manifest.json"
    try:
        man = json.loads(man_path.read_text())
    except FileNotFoundError as exc:
        raise LibraryError(
            f"{man_path}: no manifest; build a library with `nutsedge materials procedural` "
            "or an importer (`nutsedge materials import-labelme | import-masks`)"
        ) from exc
    except json.JSONDecodeError as exc:
        raise LibraryError(f"{man_path}: not JSON ({exc})") from exc
    if man.get("format") != FORMAT or man.get("version") != VERSION:
        raise LibraryError(
            f"{man_path}: format {man.get('format')!r} v{man.get('version')!r}, expected {FORMAT!r} v{VERSION}"
        )
    templates = []
    for i, e in enumerate(man.get("templates", [])):
        where = f"{man_path}: templates[{i}]"
        try:
            t = Template(
                template_id=str(e["id"]),
                rgba=_read_png_rgba(root / e["file"]),
                polygon_px=np.asarray(e["polygon_px"], dtype=np.float32).reshape(-1, 2),
                skeleton_px=np.asarray(e["skeleton_px"], dtype=np.float32).reshape(-1, 4),
                center_px=(float(e["center_px"][0]), float(e["center_px"][1])),
                skeleton_source=str(e["skeleton_source"]),
                source=str(e.get("source", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise LibraryError(f"{where}: malformed entry ({exc!r})") from exc
        templates.append(t)
    backgrounds, bids = [], []
    for i, e in enumerate(man.get("backgrounds", [])):
        try:
            backgrounds.append(read_rgb(root / e["file"]))
            bids.append(str(e["id"]))
        except (KeyError, TypeError) as exc:
            raise LibraryError(f"{man_path}: backgrounds[{i}]: malformed entry ({exc!r})") from exc
    sigma = man.get("sigma_px")
    return Library(
        templates=tuple(templates),
        backgrounds=tuple(backgrounds),
        background_ids=tuple(bids),
        sigma_px=float(sigma) if sigma is not None else None,
        meta=dict(man.get("meta", {})),
    )


def library_sigma_px(templates: Sequence[Template]) -> float:
    """σ for eq. (3) by the half-normal fit over all templates' mask-to-skeleton distances."""
    from train.synth.nspm import fit_sigma_half_normal, mask_skeleton_distances_px

    dists = [mask_skeleton_distances_px(t.mask, t.skeleton_px) for t in templates if len(t.skeleton_px)]
    if not dists:
        raise LibraryError("no template has a skeleton; σ cannot be fitted")
    return fit_sigma_half_normal(np.concatenate(dists))


def polygon_from_mask(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float32]:
    """T for a mask: the outer contour of its largest component, [P, 2] px (pixel-corner extent)."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 2), np.float32)
    c = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float32)
    return c
