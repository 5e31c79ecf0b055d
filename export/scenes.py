"""Frames drawn in code at the model's input size, for parity checks, calibration and benchmarks.

Three kinds: uniform noise, a synthetic scene (procedural turf with recombined nutsedge plants,
paper III-A.4) and a turf-only frame with no plants. All RGB uint8 [H, W, 3], seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from train.materials.procedural import procedural_materials, render_turf
from train.synth.recombine import recombine

U8Image = npt.NDArray[np.uint8]


@dataclass(frozen=True, kw_only=True)
class Frame:
    name: str
    rgb: U8Image
    """RGB uint8 [H, W, 3] at the model's input size."""
    n_plants: int
    """Plants drawn into it (-1: noise, no notion of plants)."""


def noise_frame(hw: tuple[int, int], *, seed: int) -> Frame:
    rng = np.random.default_rng(seed)
    return Frame(name=f"noise_{seed}", rgb=rng.integers(0, 256, (*hw, 3), dtype=np.uint8), n_plants=-1)


def turf_frame(hw: tuple[int, int], *, seed: int) -> Frame:
    """Bermudagrass only: a frame with no plants."""
    rng = np.random.default_rng(seed)
    return Frame(name=f"turf_{seed}", rgb=render_turf(hw[0], hw[1], rng), n_plants=0)


def scene_frame(hw: tuple[int, int], *, seed: int, n_plants: int = 4) -> Frame:
    """Procedural turf with ``n_plants`` procedural nutsedge plants pasted by III-A.4."""
    templates, _ = procedural_materials(n_templates=max(n_plants, 1), n_backgrounds=0, seed=seed)
    rng = np.random.default_rng(seed)
    background = render_turf(hw[0], hw[1], rng)
    image = recombine(background, templates, rng, n_plants=n_plants)
    return Frame(name=f"scene_{seed}", rgb=image.rgb, n_plants=len(image.plants))


def parity_frames(hw: tuple[int, int], *, seed: int = 0) -> list[Frame]:
    """Noise, a synthetic scene and a turf-only frame (the issue's "random, synthetic, no plants")."""
    return [noise_frame(hw, seed=seed), scene_frame(hw, seed=seed + 1), turf_frame(hw, seed=seed + 2)]


def calibration_frames(hw: tuple[int, int], *, count: int, seed: int = 100) -> list[Frame]:
    """Representative frames for static int8 calibration: scenes with 0-8 plants."""
    return [
        scene_frame(hw, seed=seed + i, n_plants=i % 9) if i % 4 else turf_frame(hw, seed=seed + i)
        for i in range(count)
    ]


def to_input(rgb: U8Image) -> npt.NDArray[np.float32]:
    """The contract's input from a frame already at the input size: float32 [1, 3, H, W] in [0, 1].

    The same arithmetic as edge.inference.InferenceEngine.preprocess after its resize.
    """
    return (rgb.astype(np.float32) * np.float32(1 / 255.0)).transpose(2, 0, 1)[None].copy()
