"""A small synthetic data set on disk (procedural library -> recombined images with exact labels),
for tests that run a model or the evaluation over real files."""

from __future__ import annotations

from pathlib import Path


def small_synth_set(
    root: Path,
    *,
    n_images: int,
    size_wh: tuple[int, int],
    density_per_mpx: tuple[float, float],
    n_templates: int = 3,
    patch_px: int = 160,
) -> Path:
    """Write a library and ``n_images`` images under ``root``; returns the set's annotations.json."""
    from train.materials.library import save_library
    from train.materials.procedural import procedural_materials
    from train.synth.dataset import SynthConfig, synth_dataset
    from train.synth.recombine import RecombineParams

    templates, bgs = procedural_materials(n_templates=n_templates, n_backgrounds=2, seed=1, patch_px=patch_px)
    save_library(root / "lib", templates, bgs, sigma_px=4.0)
    cfg = SynthConfig(
        n_images=n_images,
        workers=1,
        size_wh=size_wh,
        background_pool=2,
        seed=3,
        recombine=RecombineParams(density_per_mpx=density_per_mpx),
    )
    synth_dataset(root / "lib", root / "ds", cfg, progress=False)
    return root / "ds" / "annotations.json"
