"""Background synthesis (paper III-A.3): natural texture synthesis from a few turf patches.

The paper synthesises backgrounds with the texture synthesis it cites, searching candidates over
a neighbourhood of s = 24 px, in O(u·v·s²). Per-pixel synthesis (Efros-Leung) is that cost with
a huge constant; this module implements its patch-based successor, image quilting (Efros and
Freeman 2001), with the same neighbourhood: each new block is chosen by a candidate search that
compares its s-pixel-wide overlap (the already synthesised neighbourhood) with every position of
every source patch (``cv2.matchTemplate``, i.e. the O(s²) comparison per candidate done by
OpenCV), picks at random among the candidates within a tolerance of the best, and is stitched in
along the minimum-error boundary cut through the overlap. The result does not repeat the way a
tiling does, which is the paper's point: the network must not learn the patches' own patterns.

``tile_texture`` (naive tiling) and ``efros_leung_exhaustive`` (per-pixel brute force) are the
baselines of ``benchmarks/bench_synthesis.py``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

U8Image = npt.NDArray[np.uint8]
NEIGHBOURHOOD_PX = 24
"""s of III-A.3: the overlap (neighbourhood) width the candidate search compares."""


def _min_cut_keep_old(err: npt.NDArray[np.float32]) -> npt.NDArray[np.bool_]:
    """Minimum-error vertical cut through an overlap error map [rows, cols].

    Returns a boolean map that is True left of the cut (keep the old pixels there).
    """
    rows, cols = err.shape
    cost = err.astype(np.float32).copy()
    pad = np.full(cols + 2, np.inf, np.float32)
    for r in range(1, rows):
        pad[1:-1] = cost[r - 1]
        cost[r] += np.minimum(np.minimum(pad[:-2], pad[1:-1]), pad[2:])
    path = np.empty(rows, np.int64)
    j = int(np.argmin(cost[-1]))
    path[-1] = j
    for r in range(rows - 1, 0, -1):
        lo, hi = max(j - 1, 0), min(j + 2, cols)
        j = lo + int(np.argmin(cost[r - 1, lo:hi]))
        path[r - 1] = j
    return np.arange(cols)[None, :] < path[:, None]


def _as_float_sources(sources: Sequence[U8Image], block_px: int) -> list[npt.NDArray[np.float32]]:
    out = []
    for i, s in enumerate(sources):
        if s.ndim != 3 or s.shape[2] != 3:
            raise ValueError(f"source patch {i} must be RGB [H, W, 3], got shape {s.shape}")
        if s.shape[0] < block_px or s.shape[1] < block_px:
            raise ValueError(
                f"source patch {i} is {s.shape[1]}×{s.shape[0]} px, smaller than the {block_px} px block"
            )
        out.append(s.astype(np.float32))
    if not out:
        raise ValueError("texture synthesis needs at least one background patch")
    return out


def synthesize_texture(
    sources: Sequence[U8Image],
    out_hw: tuple[int, int],
    rng: np.random.Generator,
    *,
    block_px: int = 112,
    overlap_px: int = NEIGHBOURHOOD_PX,
    tolerance: float = 0.1,
    search_scale: float = 0.5,
) -> U8Image:
    """Quilt a new RGB texture of size ``out_hw`` from the source patches.

    block_px: side of a pasted block; overlap_px: s, the neighbourhood compared;
    tolerance: candidates within (1 + tolerance) × the best overlap error are equally likely;
    search_scale: the candidate search runs on images scaled by this (0.5 = 4× fewer candidates,
    each 4× cheaper), the stitching at full resolution. The error of an L-shaped overlap is the
    sum of its left and top strips, so the corner both neighbours touch counts twice.
    """
    if overlap_px <= 0 or overlap_px >= block_px:
        raise ValueError(f"overlap_px must be in (0, block_px={block_px}), got {overlap_px}")
    src = _as_float_sources(sources, block_px)
    src_small = [
        cv2.resize(s, None, fx=search_scale, fy=search_scale, interpolation=cv2.INTER_AREA) for s in src
    ]
    h, w = out_hw
    step = block_px - overlap_px
    ny = max(1, -(-(h - overlap_px) // step))
    nx = max(1, -(-(w - overlap_px) // step))
    canvas = np.zeros((ny * step + overlap_px, nx * step + overlap_px, 3), np.float32)
    b_s = max(int(round(block_px * search_scale)), 2)
    o_s = max(int(round(overlap_px * search_scale)), 1)
    for by in range(ny):
        for bx in range(nx):
            y, x = by * step, bx * step
            if by == 0 and bx == 0:
                k = int(rng.integers(len(src)))
                sy = int(rng.integers(src[k].shape[0] - block_px + 1))
                sx = int(rng.integers(src[k].shape[1] - block_px + 1))
                canvas[y : y + block_px, x : x + block_px] = src[k][sy : sy + block_px, sx : sx + block_px]
                continue
            old = canvas[y : y + block_px, x : x + block_px]
            old_s = cv2.resize(old, (b_s, b_s), interpolation=cv2.INTER_AREA)
            best: list[tuple[float, int, int, int]] = []
            for k, s_small in enumerate(src_small):
                hs, ws = s_small.shape[:2]
                err = np.zeros((hs - b_s + 1, ws - b_s + 1), np.float32)
                if bx > 0:
                    e = cv2.matchTemplate(s_small, np.ascontiguousarray(old_s[:, :o_s]), cv2.TM_SQDIFF)
                    err += e[: err.shape[0], : err.shape[1]]
                if by > 0:
                    e = cv2.matchTemplate(s_small, np.ascontiguousarray(old_s[:o_s, :]), cv2.TM_SQDIFF)
                    err += e[: err.shape[0], : err.shape[1]]
                best.extend((float(v), k, int(iy), int(ix)) for v, (iy, ix) in _low_positions(err, 8))
            emin = min(b[0] for b in best)
            pool = [b for b in best if b[0] <= emin * (1 + tolerance) + 1e-3]
            _, k, iy, ix = pool[int(rng.integers(len(pool)))]
            sy = min(int(round(iy / search_scale)), src[k].shape[0] - block_px)
            sx = min(int(round(ix / search_scale)), src[k].shape[1] - block_px)
            new = src[k][sy : sy + block_px, sx : sx + block_px]
            keep_old = np.zeros((block_px, block_px), bool)
            if bx > 0:
                e = ((new[:, :overlap_px] - old[:, :overlap_px]) ** 2).sum(-1)
                keep_old[:, :overlap_px] |= _min_cut_keep_old(e)
            if by > 0:
                e = ((new[:overlap_px, :] - old[:overlap_px, :]) ** 2).sum(-1)
                keep_old[:overlap_px, :] |= _min_cut_keep_old(e.T).T
            canvas[y : y + block_px, x : x + block_px] = np.where(keep_old[..., None], old, new)
    return np.clip(canvas[:h, :w], 0, 255).astype(np.uint8)


def _low_positions(err: npt.NDArray[np.float32], k: int) -> list[tuple[float, tuple[int, int]]]:
    """The k lowest entries of an error map with their (row, col)."""
    flat = err.ravel()
    k = min(k, flat.size)
    idx = np.argpartition(flat, k - 1)[:k]
    rows, cols = np.unravel_index(idx, err.shape)
    return [(float(flat[i]), (int(r), int(c))) for i, r, c in zip(idx, rows, cols, strict=True)]


def tile_texture(sources: Sequence[U8Image], out_hw: tuple[int, int], rng: np.random.Generator) -> U8Image:
    """Baseline: tile whole source patches side by side (what the paper argues against)."""
    h, w = out_hw
    out = np.zeros((h, w, 3), np.uint8)
    ph, pw = sources[0].shape[:2]
    for y in range(0, h, ph):
        for x in range(0, w, pw):
            s = sources[int(rng.integers(len(sources)))][:ph, :pw]
            out[y : y + ph, x : x + pw] = s[: h - y, : w - x]
    return out


def efros_leung_exhaustive(
    source: U8Image,
    out_hw: tuple[int, int],
    rng: np.random.Generator,
    *,
    neighbourhood_px: int = NEIGHBOURHOOD_PX,
) -> U8Image:
    """Baseline: per-pixel synthesis with an exhaustive candidate search (Efros-Leung style).

    Each output pixel (raster order) compares its causal s×s neighbourhood with every s×s
    window of the source: O(u·v·s²) per candidate, exactly the paper's complexity. Only for
    small crops (it is the brute-force reference of the benchmark).
    """
    s = neighbourhood_px
    half = s // 2
    src = source.astype(np.float32)
    windows = np.lib.stride_tricks.sliding_window_view(src, (s, s, 3))[:, :, 0]  # [Hy, Wx, s, s, 3]
    centre_vals = windows[:, :, half, half]
    flat = windows.reshape(-1, s * s * 3)
    h, w = out_hw
    out = np.zeros((h + 2 * half, w + 2 * half, 3), np.float32)
    known = np.zeros((h + 2 * half, w + 2 * half), bool)
    # Seed the first rows and columns with a random source crop so every pixel has context.
    sy = int(rng.integers(src.shape[0] - half))
    sx = int(rng.integers(src.shape[1] - half))
    out[:half, :] = src[sy : sy + half, :1].mean()
    out[:, :half] = src[sy : sy + half, :1].mean()
    known[:half, :] = True
    known[:, :half] = True
    for y in range(h):
        for x in range(w):
            cy, cx = y + half, x + half
            nb = out[cy - half : cy - half + s, cx - half : cx - half + s]
            m = known[cy - half : cy - half + s, cx - half : cx - half + s]
            weights = np.repeat(m.ravel(), 3).astype(np.float32)
            ssd = ((flat - nb.ravel()) ** 2) @ weights
            emin = ssd.min()
            cand = np.flatnonzero(ssd <= emin * 1.1 + 1e-3)
            pick = int(cand[int(rng.integers(len(cand)))])
            out[cy, cx] = centre_vals.reshape(-1, 3)[pick]
            known[cy, cx] = True
    del sx
    return np.clip(out[half : half + h, half : half + w], 0, 255).astype(np.uint8)
