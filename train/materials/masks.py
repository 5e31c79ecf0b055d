"""Import templates from per-pixel mask images (e.g. ../shared/data/carrot-weed, paper IV-A).

A mask PNG holds a class per pixel (carrot-weed: 0 = soil, 1 = many small narrow seedlings,
2 = larger lobed plants). The connected components (8-connected) of one class become templates;
their skeletons are *derived* (no one labelled them) and the template says so
(``skeleton_source = "derived"``). Background patches are square crops that contain only the
background class.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from train.materials.library import LibraryError, Template, polygon_from_mask, read_rgb


def read_class_mask(path: str | Path, expected_hw: tuple[int, int] | None = None) -> npt.NDArray[np.uint8]:
    """A single-channel class mask; refuses colour images and size mismatches, naming the file."""
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise LibraryError(f"{path}: cannot be read as a mask image (missing or corrupt)")
    if m.ndim != 2:
        raise LibraryError(f"{path}: a class mask must be single-channel, got shape {m.shape}")
    if expected_hw is not None and m.shape != expected_hw:
        raise LibraryError(
            f"{path}: mask is {m.shape[1]}x{m.shape[0]} but its photo is {expected_hw[1]}x{expected_hw[0]}"
        )
    return np.asarray(m, dtype=np.uint8)


def derive_skeleton(
    mask: npt.NDArray[np.bool_], *, max_leaves: int = 12
) -> tuple[npt.NDArray[np.float32], tuple[float, float]]:
    """Leaf segments S and the centre for a plant mask that has no labelled skeleton.

    Centre: the maximum of the (smoothed) distance transform, the widest point, where leaves
    meet. Leaf tips: local maxima of the contour's distance from the centre; each tip gives a
    segment centre→tip, kept if ≥ 80 % of its length lies inside the mask. With no such tip the
    principal axis through the centre stands in, cut where it leaves the mask. Segments are in
    pixel-centre coordinates.
    """
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    if not m.any():
        return np.zeros((0, 4), np.float32), (0.0, 0.0)
    dist = cv2.GaussianBlur(cv2.distanceTransform(m, cv2.DIST_L2, 5), (0, 0), 2.0)
    cy, cx = np.unravel_index(int(np.argmax(dist)), dist.shape)
    centre = np.array([cx + 0.5, cy + 0.5])
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=len).reshape(-1, 2).astype(np.float64) + 0.5
    r = np.linalg.norm(pts - centre, axis=1)
    n = len(r)
    win = max(3, n // 24)
    segs = []
    if n >= 8 and r.max() > 4:
        padded = np.concatenate([r[-win:], r, r[:win]])
        windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * win + 1)
        peaks = np.flatnonzero((r >= windows.max(axis=1)) & (r > 0.35 * r.max()))
        order = peaks[np.argsort(-r[peaks])][:max_leaves]
        for p in order:
            tip = pts[p]
            t = np.linspace(0, 1, 32)[:, None]
            line = centre + t * (tip - centre)
            iu = np.clip(line[:, 0].astype(int), 0, m.shape[1] - 1)
            iv = np.clip(line[:, 1].astype(int), 0, m.shape[0] - 1)
            if m[iv, iu].mean() >= 0.8:
                segs.append([centre[0], centre[1], tip[0], tip[1]])
    if not segs:
        # No tip qualifies: the principal axis through the centre, as far as it stays inside.
        vs, us = np.nonzero(m)
        xy = np.stack([us + 0.5, vs + 0.5], 1)
        cov = np.cov((xy - xy.mean(0)).T) if len(xy) > 2 else np.eye(2)
        axis = np.linalg.eigh(cov)[1][:, -1]
        ends = []
        for sign in (-1.0, 1.0):
            steps = np.arange(0.0, float(max(m.shape)), 1.0)
            pts = centre + sign * steps[:, None] * axis
            iu = np.clip(pts[:, 0].astype(int), 0, m.shape[1] - 1)
            iv = np.clip(pts[:, 1].astype(int), 0, m.shape[0] - 1)
            inside = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] < m.shape[1]) & (pts[:, 1] < m.shape[0])
            inside &= m[iv, iu] > 0
            stop = int(np.argmin(inside)) if not inside.all() else len(inside)
            ends.append(centre + sign * max(stop - 1, 0) * axis)
        segs.append([*ends[0], *ends[1]])
    return np.asarray(segs, np.float32), (float(centre[0]), float(centre[1]))


def templates_from_masks(
    image_rgb: npt.NDArray[np.uint8],
    class_mask: npt.NDArray[np.uint8],
    *,
    class_id: int,
    source: str,
    id_prefix: str,
    min_area_px: int = 400,
    margin_px: int = 3,
) -> list[Template]:
    """One template per connected component of ``class_id`` with at least ``min_area_px`` pixels."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (class_mask == class_id).astype(np.uint8), connectivity=8
    )
    h, w = class_mask.shape
    out: list[Template] = []
    for k in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[k])
        if area < min_area_px:
            continue
        x0, y0 = max(x - margin_px, 0), max(y - margin_px, 0)
        x1, y1 = min(x + bw + margin_px, w), min(y + bh + margin_px, h)
        comp = labels[y0:y1, x0:x1] == k
        skel, centre = derive_skeleton(comp)
        rgba = np.dstack([image_rgb[y0:y1, x0:x1], comp.astype(np.uint8) * 255])
        out.append(
            Template(
                template_id=f"{id_prefix}{len(out):03d}",
                rgba=np.ascontiguousarray(rgba),
                polygon_px=(polygon_from_mask(comp) + 0.5).astype(np.float32),
                skeleton_px=skel,
                center_px=centre,
                skeleton_source="derived",
                source=f"{source}#{k}",
            )
        )
    return out


def background_patches(
    image_rgb: npt.NDArray[np.uint8],
    class_mask: npt.NDArray[np.uint8],
    *,
    background_class: int | tuple[int, ...],
    patch_px: int,
    max_patches: int,
    rng: np.random.Generator,
    margin_px: int = 0,
) -> list[npt.NDArray[np.uint8]]:
    """Non-overlapping square crops that contain only ``background_class`` pixels (one class or
    several, e.g. soil and crop: the crop then stays in the background as a hard negative) and
    no other pixel within ``margin_px``."""
    allowed = (background_class,) if isinstance(background_class, int) else background_class
    bad = np.asarray(~np.isin(class_mask, allowed), dtype=np.uint8)
    if margin_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1,) * 2)
        bad = np.asarray(cv2.dilate(bad, kernel), dtype=np.uint8)
    integral = cv2.integral(bad)
    h, w = class_mask.shape
    if h < patch_px or w < patch_px:
        return []
    ys, xs = np.mgrid[0 : h - patch_px + 1 : 8, 0 : w - patch_px + 1 : 8]
    ys, xs = ys.ravel(), xs.ravel()
    p = patch_px
    count = integral[ys + p, xs + p] - integral[ys, xs + p] - integral[ys + p, xs] + integral[ys, xs]
    free = np.flatnonzero(count == 0)
    rng.shuffle(free)
    taken: list[tuple[int, int]] = []
    for i in free:
        y, x = int(ys[i]), int(xs[i])
        if all(abs(y - ty) >= p or abs(x - tx) >= p for ty, tx in taken):
            taken.append((y, x))
            if len(taken) >= max_patches:
                break
    return [np.ascontiguousarray(image_rgb[y : y + p, x : x + p]) for y, x in taken]


def import_mask_folder(
    images_dir: Path,
    masks_dir: Path,
    *,
    class_id: int,
    background_class: int | tuple[int, ...] = 0,
    patch_px: int = 160,
    patches_per_image: int = 2,
    min_area_px: int = 400,
    seed: int = 0,
    only: list[str] | None = None,
) -> tuple[list[Template], list[npt.NDArray[np.uint8]], list[str]]:
    """Templates and background patches from every photo with a mask of the same stem."""
    rng = np.random.default_rng(seed)
    photos = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if only is not None:
        keep = set(only)
        photos = [p for p in photos if p.stem in keep or p.name in keep]
    if not photos:
        raise LibraryError(f"{images_dir}: no .jpg/.png photos found")
    templates: list[Template] = []
    backgrounds: list[npt.NDArray[np.uint8]] = []
    bg_ids: list[str] = []
    for photo in photos:
        mask_path = masks_dir / f"{photo.stem}.png"
        if not mask_path.exists():
            raise LibraryError(f"{photo}: no mask {mask_path.name} in {masks_dir}")
        rgb = read_rgb(photo)
        cm = read_class_mask(mask_path, rgb.shape[:2])
        for t in templates_from_masks(
            rgb,
            cm,
            class_id=class_id,
            source=photo.name,
            id_prefix=f"{photo.stem}_c{class_id}_",
            min_area_px=min_area_px,
        ):
            templates.append(t)
        for j, patch in enumerate(
            background_patches(
                rgb,
                cm,
                background_class=background_class,
                patch_px=patch_px,
                max_patches=patches_per_image,
                rng=rng,
                margin_px=8,
            )
        ):
            backgrounds.append(patch)
            bg_ids.append(f"{photo.stem}_bg{j}")
    return templates, backgrounds, bg_ids
