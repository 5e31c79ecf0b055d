"""A contact sheet a person can look at: synthetic images with masks, skeletons and P_S."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from train.coco import ImageRecord, load_coco
from train.materials.library import read_rgb, write_image
from train.synth.nspm import DEFAULT_SIGMA_PX, nspm_image

U8Image = npt.NDArray[np.uint8]


def _colour(k: int) -> tuple[int, int, int]:
    hue = (k * 47) % 180
    rgb = cv2.cvtColor(np.array([[[hue, 220, 255]]], np.uint8), cv2.COLOR_HSV2RGB)[0, 0]
    return int(rgb[0]), int(rgb[1]), int(rgb[2])


def overlay(rec: ImageRecord, rgb: U8Image) -> U8Image:
    """Masks tinted per plant, boxes, skeleton segments (red) and centres (white)."""
    out = rgb.astype(np.float32)
    for k, inst in enumerate(rec.instances):
        if inst.mask is not None:
            c = np.array(_colour(k), np.float32)
            out[inst.mask] = out[inst.mask] * 0.55 + c * 0.45
    img = np.clip(out, 0, 255).astype(np.uint8)
    for k, inst in enumerate(rec.instances):
        x0, y0, x1, y1 = (int(round(v)) for v in inst.box_xyxy_px)
        cv2.rectangle(img, (x0, y0), (x1, y1), _colour(k), 2)
        for u1, v1, u2, v2 in inst.skeleton_px:
            cv2.line(img, (int(u1), int(v1)), (int(u2), int(v2)), (255, 30, 30), 2, cv2.LINE_AA)
        if inst.center_px is not None:
            cv2.circle(img, (int(inst.center_px[0]), int(inst.center_px[1])), 5, (255, 255, 255), -1)
    return img


def nspm_panel(rec: ImageRecord, rgb: U8Image, sigma_px: float = DEFAULT_SIGMA_PX) -> U8Image:
    """P_S (eq. (4)) as a heat map over the grey image."""
    boxes = np.array([i.box_xyxy_px for i in rec.instances], np.float32).reshape(-1, 4)
    p = nspm_image([i.skeleton_px for i in rec.instances], boxes, rgb.shape[:2], sigma_px)
    heat = cv2.cvtColor(
        cv2.applyColorMap((p * 255).astype(np.uint8), cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB
    )
    grey = cv2.cvtColor(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    a = (0.25 + 0.75 * p)[..., None]
    return np.clip(grey * (1 - a) + heat * a, 0, 255).astype(np.uint8)


def appearance_caption(look: dict[str, Any]) -> str:
    """One line of what train.synth.appearance drew for an image ("" when nothing was)."""
    parts = []
    if "gain" in look:
        parts.append(f"gain {look['gain']:.2f} wb {look['wb_r']:.2f}/{look['wb_b']:.2f}")
    if "shadow_darkening" in look:
        parts.append(f"shadow {look['shadow_darkening']:.2f}x{look['shadow_cover']:.0%}")
    if "motion_blur_px" in look:
        parts.append(f"blur {look['motion_blur_px']:.0f}px")
    if "defocus_sigma_px" in look:
        parts.append(f"defocus {look['defocus_sigma_px']:.1f}")
    if "noise_sigma" in look:
        parts.append(f"noise {look['noise_sigma']:.1f}")
    plants = look.get("plants", [])
    if plants:
        parts.append(f"turf-like {sum(bool(q.get('turf_like')) for q in plants)}/{len(plants)}")
    return "  ".join(parts)


def contact_sheet(
    dataset_json: str | Path,
    out_png: str | Path,
    *,
    n: int = 6,
    tile_w: int = 480,
    sigma_px: float = DEFAULT_SIGMA_PX,
) -> Path:
    """Write a PNG: one row per image (image | masks, boxes, skeletons, centres | P_S)."""
    records = load_coco(dataset_json)[:n]
    if not records:
        raise ValueError(f"{dataset_json}: the dataset has no images to show")
    looks = {
        im.get("id"): im.get("appearance", {}) for im in json.loads(Path(dataset_json).read_text())["images"]
    }
    rows = []
    for rec in records:
        rgb = read_rgb(rec.path)
        scale = tile_w / rgb.shape[1]
        size = (tile_w, int(round(rgb.shape[0] * scale)))
        raw = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        mid = cv2.resize(overlay(rec, rgb), size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(nspm_panel(rec, rgb, sigma_px), size, interpolation=cv2.INTER_AREA)
        titles = (
            f"#{rec.image_id}  {len(rec.instances)} plants",
            "masks, boxes, skeletons, centres",
            f"P_S (NSPM, eq. 4), sigma={sigma_px:g} px",
        )
        for panel, text in zip((raw, mid, right), titles, strict=True):
            cv2.putText(panel, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2, cv2.LINE_AA)
        caption = appearance_caption(looks.get(rec.image_id) or {})
        if caption:
            cv2.putText(
                raw,
                caption,
                (8, size[1] - 10),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
        gap_v = np.full((size[1], 6, 3), 255, np.uint8)
        rows.append(np.concatenate([raw, gap_v, mid, gap_v, right], axis=1))
    gap = np.full((6, rows[0].shape[1], 3), 255, np.uint8)
    sheet = np.asarray(np.concatenate([x for r in rows for x in (r, gap)][:-1], axis=0), np.uint8)
    write_image(out_png, sheet)
    return Path(out_png)
