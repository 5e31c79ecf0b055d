"""``nutsedge synth images``: a synthetic dataset from a material library (paper III-A).

Backgrounds: a pool of large backgrounds is synthesised once per dataset by texture synthesis
(III-A.3) and stored in ``DIR/backgrounds/``; each image takes a random crop of a random pool
member, flipped at random. Synthesis of a 1.25×-size background costs ~2 s, a whole image with
its labels a small fraction of that, so this reuse is what makes ≥ 2 images/s possible; the pool
size sets how many distinct backgrounds the network sees (``--background-pool``).

Each image i is drawn from its own seed (``SeedSequence(seed, spawn_key=(i,))``), so a dataset is
the same whatever the number of workers or shards. Every image writes ``images/NNNNNN.jpg`` and
then ``labels/NNNNNN.json`` (atomically): re-running fills in what is missing, ``--shard K/N``
writes only the images with ``i % N == K``, and ``merge`` builds the COCO files of
:mod:`train.coco` from whatever label files exist (so shards from many machines merge into one
dataset by copying their folders together).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from train.coco import CATEGORY, rle_encode
from train.materials.library import Library, load_library, read_rgb, write_image
from train.progress import Progress
from train.synth.appearance import AppearanceParams
from train.synth.recombine import PastedPlant, RecombineParams, SyntheticImage, recombine
from train.synth.texture import synthesize_texture

POOL_OVERSIZE = 1.25


@dataclass(frozen=True)
class SynthConfig:
    """What ``nutsedge synth images`` makes; validated once."""

    n_images: int
    size_wh: tuple[int, int] = (1200, 800)
    seed: int = 0
    recombine: RecombineParams = field(default_factory=RecombineParams)
    background_pool: int = 8
    jpeg_quality: int = 92
    workers: int = 0
    """0 = every core."""
    shard: tuple[int, int] = (0, 1)
    appearance: AppearanceParams | None = None
    """Appearance randomisation (train.synth.appearance); None = the paper's images only. Its
    drawn JPEG quality replaces ``jpeg_quality``."""

    def __post_init__(self) -> None:
        if self.n_images < 0:
            raise ValueError(f"n_images must be >= 0, got {self.n_images}")
        w, h = self.size_wh
        if w < 64 or h < 64:
            raise ValueError(f"size must be at least 64x64 px, got {w}x{h}")
        if self.background_pool < 1:
            raise ValueError(f"background_pool must be >= 1, got {self.background_pool}")
        k, n = self.shard
        if not (n >= 1 and 0 <= k < n):
            raise ValueError(f"shard must be K/N with 0 <= K < N, got {k}/{n}")

    @property
    def n_workers(self) -> int:
        return self.workers if self.workers > 0 else (os.cpu_count() or 1)


def image_rng(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    """The generator of image ``index`` (stream 0) or of background pool member (stream 1)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, index)))


def _pool_path(out_dir: Path, j: int) -> Path:
    return out_dir / "backgrounds" / f"pool_{j:03d}.png"


def _make_pool_member(args: tuple[str, str, int, int, int, int]) -> str:
    lib_dir, out_dir, j, seed, w, h = args
    path = _pool_path(Path(out_dir), j)
    if not path.exists():
        cv2.setNumThreads(1)
        lib = load_library(lib_dir)
        if not lib.backgrounds:
            raise ValueError(f"{lib_dir}: the library has no background patches")
        size = (int(h * POOL_OVERSIZE), int(w * POOL_OVERSIZE))
        write_image(path, synthesize_texture(lib.backgrounds, size, image_rng(seed, j, stream=1)))
    return str(path)


def crop_background(pool: list[np.ndarray], size_wh: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random crop of a random pool member, flipped at random: RGB uint8 [h, w, 3]."""
    w, h = size_wh
    src = pool[int(rng.integers(len(pool)))]
    y = int(rng.integers(src.shape[0] - h + 1))
    x = int(rng.integers(src.shape[1] - w + 1))
    crop = src[y : y + h, x : x + w]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    if rng.random() < 0.5:
        crop = crop[::-1]
    return np.ascontiguousarray(crop)


def coco_box_xyxy_px(p: PastedPlant) -> tuple[float, float, float, float]:
    """COCO's box is the visible extent: for a plant partly hidden by plants pasted above it, the
    extent of its visible pixels (inside its polygon's box B_T, eq. (2)); otherwise B_T itself."""
    if int(p.mask.sum()) >= p.full_area_px:
        return p.box_xyxy_px
    rows = np.flatnonzero(p.mask.any(axis=1))
    cols = np.flatnonzero(p.mask.any(axis=0))
    bx0, by0, bx1, by1 = p.box_xyxy_px
    return (
        max(bx0, float(cols[0])),
        max(by0, float(rows[0])),
        min(bx1, float(cols[-1] + 1)),
        min(by1, float(rows[-1] + 1)),
    )


def image_record(index: int, img: SyntheticImage, file_name: str) -> dict[str, Any]:
    """The per-image label file: the image and every plant with all it is known about."""
    h, w = img.rgb.shape[:2]
    anns = []
    for k, p in enumerate(img.plants):
        area = int(p.mask.sum())
        if area == 0:
            continue  # entirely hidden by plants above it
        x0, y0, x1, y1 = coco_box_xyxy_px(p)
        anns.append(
            {
                "id": index * 1000 + k,
                "image_id": index,
                "category_id": CATEGORY["id"],
                "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                "area": area,
                "iscrowd": 0,
                "segmentation": rle_encode(p.mask),
                "skeleton": np.round(p.skeleton_px, 2).tolist(),
                "center_px": [round(p.center_px[0], 2), round(p.center_px[1], 2)],
                "template_id": p.template_id,
                "occluded_fraction": round(p.occluded_fraction, 4),
            }
        )
    return {
        "image": {
            "id": index,
            "file_name": file_name,
            "width": w,
            "height": h,
            "annotation_level": "mask",
            "value_scale": round(img.value_scale, 4),
            **({"appearance": img.appearance} if img.appearance else {}),
        },
        "annotations": anns,
    }


class _Worker:
    """Per-process state: the library's templates and the background pool, loaded once."""

    lib: Library
    pool: list[np.ndarray]
    cfg: SynthConfig
    out_dir: Path


_STATE = _Worker()


def _init_worker(lib_dir: str, out_dir: str, cfg: SynthConfig, pool_paths: list[str]) -> None:
    cv2.setNumThreads(1)
    _STATE.lib = load_library(lib_dir)
    _STATE.pool = [read_rgb(p) for p in pool_paths]
    _STATE.cfg = cfg
    _STATE.out_dir = Path(out_dir)


def _synth_one(index: int) -> int:
    """Make image ``index`` unless its label file exists; returns its plant count."""
    cfg, out = _STATE.cfg, _STATE.out_dir
    label_path = out / "labels" / f"{index:06d}.json"
    if label_path.exists():
        return -1
    rng = image_rng(cfg.seed, index)
    bg = crop_background(_STATE.pool, cfg.size_wh, rng)
    img = recombine(bg, _STATE.lib.templates, rng, params=cfg.recombine, appearance=cfg.appearance)
    file_name = f"images/{index:06d}.jpg"
    quality = img.jpeg_quality if img.jpeg_quality is not None else cfg.jpeg_quality
    write_image(out / file_name, img.rgb, jpeg_quality=quality)
    rec = image_record(index, img, file_name)
    tmp = label_path.with_name(f".{label_path.name}.tmp")
    label_path.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_text(json.dumps(rec))
    os.replace(tmp, label_path)
    return len(rec["annotations"])


def shard_indices(n_images: int, shard: tuple[int, int]) -> list[int]:
    k, n = shard
    return list(range(k, n_images, n))


def synth_dataset(
    lib_dir: str | Path, out_dir: str | Path, cfg: SynthConfig, *, progress: bool = True
) -> dict[str, Any]:
    """Make (or complete) a dataset; returns a summary. Memory stays bounded whatever N."""
    lib_dir, out_dir = Path(lib_dir), Path(out_dir)
    lib = load_library(lib_dir)  # fail here, clearly, before any worker starts
    if cfg.n_images and not lib.templates:
        raise ValueError(f"{lib_dir}: the library has no nutsedge templates")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "synth_config.json").write_text(
        json.dumps(
            {
                "library": str(lib_dir),
                "n_images": cfg.n_images,
                "seed": cfg.seed,
                "size_wh": list(cfg.size_wh),
                "density_per_mpx": list(cfg.recombine.density_per_mpx),
                "value_scale": list(cfg.recombine.value_scale),
                "background_pool": cfg.background_pool,
                "appearance": cfg.appearance.to_dict() if cfg.appearance is not None else None,
            },
            indent=1,
        )
    )
    w, h = cfg.size_wh
    jobs = [(str(lib_dir), str(out_dir), j, cfg.seed, w, h) for j in range(cfg.background_pool)]
    todo = [
        i
        for i in shard_indices(cfg.n_images, cfg.shard)
        if not (out_dir / "labels" / f"{i:06d}.json").exists()
    ]
    ctx = mp.get_context("spawn")
    made, plants = 0, 0
    quiet = None if progress else open(os.devnull, "w")  # noqa: SIM115 (closed with the bars)
    with (
        ctx.Pool(min(cfg.n_workers, max(len(jobs), 1))) as pool,
        Progress(len(jobs), "backgrounds (texture synthesis)", stream=quiet) as bg_bar,
    ):
        pool_paths = []
        for path in pool.imap(_make_pool_member, jobs):
            pool_paths.append(path)
            bg_bar.update(1)
    if todo:
        with (
            ctx.Pool(
                cfg.n_workers,
                initializer=_init_worker,
                initargs=(str(lib_dir), str(out_dir), cfg, pool_paths),
            ) as pool,
            Progress(len(todo), "synth", stream=quiet) as bar,
        ):
            for n in pool.imap_unordered(_synth_one, todo, chunksize=2):
                if n >= 0:
                    made += 1
                    plants += n
                bar.update(1)
    if quiet is not None:
        quiet.close()
    summary = merge_dataset(out_dir)
    summary.update({"made_now": made, "plants_made_now": plants})
    return summary


def _label_files(out_dir: Path) -> Iterator[Path]:
    yield from sorted((out_dir / "labels").glob("[0-9]*.json"))


def _library_sigma(out_dir: Path) -> float | None:
    """σ fitted for the library this dataset was made from (its manifest), if recorded."""
    try:
        lib = json.loads((out_dir / "synth_config.json").read_text())["library"]
        sigma = json.loads((Path(lib) / "manifest.json").read_text()).get("sigma_px")
    except (OSError, KeyError, ValueError, TypeError):
        return None
    return round(float(sigma), 3) if isinstance(sigma, (int, float)) and sigma > 0 else None


def merge_dataset(out_dir: str | Path) -> dict[str, Any]:
    """Build annotations.json, coco_sb.json (D_sb) and coco_sp.json (D_sp) from the label files."""
    out_dir = Path(out_dir)
    images, anns = [], []
    for path in _label_files(out_dir):
        rec = json.loads(path.read_text())
        images.append(rec["image"])
        anns.extend(rec["annotations"])
    info: dict[str, Any] = {"description": "nutsedge synthetic dataset (paper III-A)", "version": 1}
    sigma = _library_sigma(out_dir)
    if sigma is not None:
        info["sigma_px"] = sigma  # the library's fit of eq. (3); training uses it unless its config sets σ
    full = {"info": info, "images": images, "annotations": anns, "categories": [CATEGORY]}
    sb_images = [{**im, "annotation_level": "mask"} for im in images]
    sb_anns = [{k: v for k, v in a.items() if k not in ("skeleton", "center_px")} for a in anns]
    sp_images = [{**im, "annotation_level": "skeleton"} for im in images]
    sp_anns = [{k: v for k, v in a.items() if k != "segmentation"} for a in anns]
    for name, doc in (
        ("annotations.json", full),
        ("coco_sb.json", {**full, "images": sb_images, "annotations": sb_anns}),
        ("coco_sp.json", {**full, "images": sp_images, "annotations": sp_anns}),
    ):
        tmp = out_dir / f".{name}.tmp"
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, out_dir / name)
    return {"images": len(images), "annotations": len(anns), "dir": str(out_dir)}
