"""The data sets of a study: procedural libraries, D_sb / D_sp, the D_r stand-in (noisy boxes)
and D_t_S, each step skipped once its folder is complete."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from train.tables.study import BoxNoise, DataSpec, StudySpec

# --------------------------------------------------------------------------------------------
# The D_r stand-in: noisy boxes
# --------------------------------------------------------------------------------------------


def noisy_boxes(
    boxes_xyxy_px: npt.NDArray[np.floating],
    *,
    image_wh: tuple[int, int],
    noise: BoxNoise,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Simulated human boxes (BoxNoise): (kept boxes float64 [K, 4] xyxy px, their indices [K]).

    Empty input gives empty output. The draws per box are fixed (one keep draw, four offsets), so
    a box's noise does not depend on how many boxes were dropped before it.
    """
    b = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    n = len(b)
    keep_draw = rng.random(n)
    offsets = rng.uniform(-1.0, 1.0, size=(n, 4)) * noise.edge_jitter_frac
    bw, bh = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    size = np.stack([bw, bh, bw, bh], axis=1)
    out = b + offsets * size
    w, h = image_wh
    out[:, [0, 2]] = out[:, [0, 2]].clip(0, w)
    out[:, [1, 3]] = out[:, [1, 3]].clip(0, h)
    kept = np.flatnonzero(keep_draw >= noise.miss_prob).astype(np.int64)
    return out[kept], kept


def write_box_view(dataset_dir: Path, out_json: Path, *, noise: BoxNoise, seed: int) -> dict[str, int]:
    """coco_r.json beside a synthetic set's annotations.json: boxes only, through BoxNoise."""
    doc = json.loads((dataset_dir / "annotations.json").read_text())
    by_image: dict[int, list[dict[str, Any]]] = {}
    for a in doc["annotations"]:
        by_image.setdefault(int(a["image_id"]), []).append(a)
    images, anns = [], []
    for im in doc["images"]:
        image_id = int(im["id"])
        mine = by_image.get(image_id, [])
        xyxy = np.array([[x, y, x + bw, y + bh] for x, y, bw, bh in (a["bbox"] for a in mine)]).reshape(-1, 4)
        rng = np.random.default_rng([seed, image_id])
        boxes, kept = noisy_boxes(xyxy, image_wh=(int(im["width"]), int(im["height"])), noise=noise, rng=rng)
        images.append({**im, "annotation_level": "box"})
        for box, k in zip(boxes, kept, strict=True):
            x0, y0, x1, y1 = (float(v) for v in box)
            anns.append(
                {
                    "id": mine[int(k)]["id"],
                    "image_id": image_id,
                    "category_id": mine[int(k)]["category_id"],
                    "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                    "area": round((x1 - x0) * (y1 - y0), 2),
                    "iscrowd": 0,
                }
            )
    info = {
        **doc.get("info", {}),
        "description": "D_r stand-in: synthetic images, noisy boxes (train/tables/data.py)",
    }
    info["box_noise"] = {
        "edge_jitter_frac": noise.edge_jitter_frac,
        "miss_prob": noise.miss_prob,
        "seed": seed,
    }
    write_json(
        out_json, {"info": info, "images": images, "annotations": anns, "categories": doc["categories"]}
    )
    return {"images": len(images), "boxes": len(anns), "true_boxes": len(doc["annotations"])}


@dataclass(frozen=True, kw_only=True)
class DataPaths:
    sb_json: Path
    sp_json: Path
    r_json: Path
    test_json: Path
    n_train: int
    n_raw: int


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------

DONE = ".tables_done"
"""Marker file written into a folder once the step that fills it has finished."""


def write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def is_done(folder: Path) -> bool:
    return (folder / DONE).is_file()


def mark_done(folder: Path, info: Mapping[str, Any]) -> None:
    write_json(folder / DONE, dict(info))


def build_library(folder: Path, *, n_templates: int, n_backgrounds: int, seed: int, patch_px: int) -> None:
    """A procedural library; with one seed, templates / patches are the same whatever the counts
    (SeedSequence.spawn), so a smaller study library is a subset of a larger one."""
    if is_done(folder):
        return
    from train.materials.library import library_sigma_px, save_library
    from train.materials.procedural import procedural_materials

    templates, backgrounds = procedural_materials(
        n_templates=n_templates, n_backgrounds=n_backgrounds, seed=seed, patch_px=patch_px
    )
    save_library(
        folder,
        templates,
        backgrounds,
        sigma_px=library_sigma_px(templates),
        meta={"kind": "procedural", "seed": seed},
    )
    mark_done(folder, {"templates": n_templates, "backgrounds": n_backgrounds, "seed": seed})


def build_synth(
    folder: Path, library: Path, *, n_images: int, seed: int, data: DataSpec, appearance: str = "paper"
) -> None:
    """A synthetic set of ``n_images`` from ``library`` (``appearance``: a preset or TOML file of
    train.synth.appearance; "paper": none)."""
    if is_done(folder):
        return
    from train.synth.appearance import load_appearance
    from train.synth.dataset import SynthConfig, synth_dataset
    from train.synth.recombine import RecombineParams

    cfg = SynthConfig(
        n_images=n_images,
        size_wh=data.image_wh,
        seed=seed,
        recombine=RecombineParams(density_per_mpx=data.density_per_mpx),
        background_pool=data.background_pool,
        workers=data.workers,
        appearance=load_appearance(appearance),
    )
    summary = synth_dataset(library, folder, cfg, progress=False)
    mark_done(folder, summary)


def data_paths(study: StudySpec, out: Path) -> DataPaths:
    """Where :func:`build_data` puts the data sets under ``out``."""
    root = out / "data"
    return DataPaths(
        sb_json=root / "synth" / "coco_sb.json",
        sp_json=root / "synth" / "coco_sp.json",
        r_json=root / "raw" / "coco_r.json",
        test_json=root / "test" / "annotations.json",
        n_train=study.data.n_train,
        n_raw=study.data.n_raw,
    )


def build_data(study: StudySpec, out: Path, log: Callable[[str], None]) -> DataPaths:
    """Libraries, D_sb/D_sp, the D_r stand-in and D_t_S (skipped where already complete).

    Seeds: the test library is drawn from ``seed + 1000`` (no template or patch in common with
    the training library); D_sp, D_r and D_t_S images from ``seed``, ``seed + 1``, ``seed + 2``."""
    d, root = study.data, out / "data"
    seeds = {
        "lib_train": d.seed,
        "lib_test": d.seed + 1000,
        "synth": d.seed,
        "raw": d.seed + 1,
        "test": d.seed + 2,
    }
    t0 = time.monotonic()
    build_library(
        root / "lib_train",
        n_templates=d.n_templates,
        n_backgrounds=d.n_backgrounds,
        seed=seeds["lib_train"],
        patch_px=d.patch_px,
    )
    build_library(
        root / "lib_test",
        n_templates=d.n_test_templates,
        n_backgrounds=d.n_test_backgrounds,
        seed=seeds["lib_test"],
        patch_px=d.patch_px,
    )
    build_synth(
        root / "synth",
        root / "lib_train",
        n_images=d.n_train,
        seed=seeds["synth"],
        data=d,
        appearance=d.appearance,
    )
    build_synth(
        root / "raw", root / "lib_train", n_images=d.n_raw, seed=seeds["raw"], data=d, appearance=d.appearance
    )
    r_json = root / "raw" / "coco_r.json"
    if not r_json.is_file():
        info = write_box_view(root / "raw", r_json, noise=d.box_noise, seed=seeds["raw"])
        log(
            f"D_r stand-in: {info['boxes']} noisy boxes of {info['true_boxes']} plants on {info['images']} images"
        )
    build_synth(
        root / "test",
        root / "lib_test",
        n_images=d.n_test,
        seed=seeds["test"],
        data=d,
        appearance=d.test_appearance,
    )
    log(f"data ready in {root} ({time.monotonic() - t0:.1f} s)")
    return data_paths(study, out)
