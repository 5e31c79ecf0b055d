"""A tiny drawn dataset in the contract of train/coco.py, for tests, demos and benchmarks.

"Plants" are a few green line-leaves radiating from a centre on a darker textured background;
each plant's mask is its visible drawn pixels, its skeleton the centre-to-tip segments, its box
the mask's bounds. Not a model of turf: the real generator is train/synth.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from train.coco import CATEGORY, rle_encode


def write_toy_coco(
    folder: Path,
    *,
    n_images: int,
    width_px: int,
    height_px: int,
    level: str,
    seed: int = 0,
    plants_per_image: tuple[int, int] = (1, 3),
    leaf_width_px: int = 3,
    name: str = "coco.json",
) -> Path:
    """Draw ``n_images`` images into ``folder/images`` and write ``folder/name``; returns its path.

    level: the images' annotation_level ("box", "mask" or "skeleton"); masks are written for
    "mask", skeletons for "skeleton", boxes always.
    """
    rng = np.random.default_rng(seed)
    img_dir = folder / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    ann_id = 1
    scale = min(width_px, height_px)
    for i in range(n_images):
        base = rng.integers(25, 60, size=(height_px, width_px, 1)).astype(np.uint8)
        img = np.concatenate([base // 2, base, base // 2 + 10], axis=2)
        img = cv2.GaussianBlur(img, (3, 3), 0)
        n = int(rng.integers(plants_per_image[0], plants_per_image[1] + 1))
        plants = []
        for _ in range(n):
            cx, cy = rng.uniform(0.2, 0.8) * width_px, rng.uniform(0.2, 0.8) * height_px
            segs: list[list[float]] = []
            for _ in range(int(rng.integers(3, 6))):
                ang = rng.uniform(0, 2 * np.pi)
                length = rng.uniform(0.12, 0.3) * scale
                segs.append([cx, cy, cx + length * np.cos(ang), cy + length * np.sin(ang)])
            plants.append(np.asarray(segs, np.float32))
        masks: list[npt.NDArray[np.bool_]] = []
        for plant in plants:
            m = np.zeros((height_px, width_px), np.uint8)
            for u1, v1, u2, v2 in plant:
                cv2.line(
                    m,
                    (round(float(u1)), round(float(v1))),
                    (round(float(u2)), round(float(v2))),
                    1,
                    leaf_width_px,
                )
            green = (int(rng.integers(20, 60)), int(rng.integers(150, 230)), int(rng.integers(40, 90)))
            img[m > 0] = green
            for prev in masks:  # later plants hide earlier ones
                prev &= m == 0
            masks.append(m > 0)
        fname = f"images/{i:04d}.png"
        cv2.imwrite(str(folder / fname), img)
        images.append(
            {"id": i, "file_name": fname, "width": width_px, "height": height_px, "annotation_level": level}
        )
        for plant, vis in zip(plants, masks, strict=True):
            ys, xs = np.nonzero(vis)
            if len(xs) == 0:
                continue
            x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
            ann: dict[str, object] = {
                "id": ann_id,
                "image_id": i,
                "category_id": 1,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": int(vis.sum()),
                "iscrowd": 0,
                "center_px": [float(plant[0, 0]), float(plant[0, 1])],
            }
            if level == "mask":
                ann["segmentation"] = rle_encode(vis)
            if level == "skeleton":
                ann["skeleton"] = plant.round(2).tolist()
            anns.append(ann)
            ann_id += 1
    out = folder / name
    out.write_text(json.dumps({"images": images, "annotations": anns, "categories": [CATEGORY]}))
    return out
