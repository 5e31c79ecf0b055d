"""``nutsedge synth``: synthetic datasets (paper III-A.3, A.4) and pictures of them.

nutsedge synth images --library LIB --out DIR -n 100 [--seed 0] [--size 1200x800]
                      [--density 5,10] [--workers 0] [--shard K/N] [--background-pool 8]
nutsedge synth merge DIR          (after copying shards together)
nutsedge synth sheet DIR [--out DIR/contact_sheet.png] [-n 6]
nutsedge synth demo [--out runs/demo] [-n 12]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from train.coco import DatasetError
from train.materials.library import LibraryError


def _pair(text: str, sep: str, kind: type = float) -> tuple[Any, Any]:
    parts = text.split(sep)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two values separated by {sep!r}, got {text!r}")
    try:
        return (kind(parts[0]), kind(parts[1]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from exc


def _config(a: argparse.Namespace):  # type: ignore[no-untyped-def]
    from train.synth.appearance import load_appearance
    from train.synth.dataset import SynthConfig
    from train.synth.recombine import RecombineParams

    return SynthConfig(
        appearance=load_appearance(a.appearance),
        n_images=a.n,
        size_wh=a.size,
        seed=a.seed,
        recombine=RecombineParams(density_per_mpx=a.density),
        background_pool=a.background_pool,
        workers=a.workers,
        shard=a.shard,
    )


def _images(a: argparse.Namespace) -> int:
    from train.synth.dataset import synth_dataset

    t0 = time.monotonic()
    summary = synth_dataset(a.library, a.out, _config(a))
    dt = time.monotonic() - t0
    print(json.dumps({**summary, "seconds": round(dt, 1)}))
    return 0


def _merge(a: argparse.Namespace) -> int:
    from train.synth.dataset import merge_dataset

    print(json.dumps(merge_dataset(a.dir)))
    return 0


def _sheet(a: argparse.Namespace) -> int:
    from train.synth.sheet import contact_sheet

    out = a.out or str(Path(a.dir) / "contact_sheet.png")
    print(contact_sheet(Path(a.dir) / "annotations.json", out, n=a.n, sigma_px=a.sigma))
    return 0


def _demo(a: argparse.Namespace) -> int:
    from train.materials.library import library_sigma_px, save_library
    from train.materials.procedural import procedural_materials
    from train.synth.dataset import SynthConfig, synth_dataset
    from train.synth.sheet import contact_sheet

    root = Path(a.out)
    lib = root / "library"
    if not (lib / "manifest.json").exists():
        print(f"rendering a procedural material library into {lib} ...", file=sys.stderr)
        templates, backgrounds = procedural_materials(n_templates=24, n_backgrounds=8, seed=a.seed)
        save_library(
            lib, templates, backgrounds, sigma_px=library_sigma_px(templates), meta={"kind": "procedural"}
        )
    t0 = time.monotonic()
    summary = synth_dataset(lib, root / "dataset", SynthConfig(n_images=a.n, seed=a.seed, background_pool=4))
    sheet = contact_sheet(root / "dataset" / "annotations.json", root / "contact_sheet.png", n=min(a.n, 6))
    print(
        f"synthetic dataset: {summary['images']} images, {summary['annotations']} plants in {root / 'dataset'} "
        f"({time.monotonic() - t0:.1f} s)\ncontact sheet: {sheet}"
    )
    return 0


def _field(a: argparse.Namespace) -> int:
    from train.synth.appearance import load_appearance
    from train.synth.field import FieldConfig, synth_field

    cfg = FieldConfig(
        appearance=load_appearance(a.appearance),
        appearance_name=a.appearance,
        length_m=a.length_m,
        width_m=a.width_m,
        px_per_m=a.px_per_m,
        density_per_m2=a.density,
        lighting=a.lighting,
        seed=a.seed,
    )
    t0 = time.monotonic()
    path = synth_field(a.out, cfg, library_dir=a.library)
    n = len(json.loads(path.read_text())["plants"])
    print(f"wrote {path} ({n} plants over {cfg.length_m} m x {cfg.width_m} m, {time.monotonic() - t0:.1f} s)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nutsedge synth", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("images", help="make (or complete) a synthetic dataset")
    s.add_argument("--library", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("-n", type=int, required=True, help="number of images in the whole dataset")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--size", type=lambda t: _pair(t, "x", int), default=(1200, 800), help="WxH, default 1200x800"
    )
    s.add_argument(
        "--density", type=lambda t: _pair(t, ","), default=(5.0, 10.0), help="plants per megapixel, LOW,HIGH"
    )
    s.add_argument("--background-pool", type=int, default=8)
    s.add_argument(
        "--appearance",
        default="paper",
        help="appearance randomisation: a preset (paper = none, randomised = the v2 training ranges, "
        "hard = held-out ranges past them) or a TOML file with an [appearance] table "
        "(train/synth/appearance.py names every key)",
    )
    s.add_argument("--workers", type=int, default=0, help="processes (0 = every core)")
    s.add_argument(
        "--shard", type=lambda t: _pair(t, "/", int), default=(0, 1), help="K/N: write the K-th of N parts"
    )
    s.set_defaults(fn=_images)
    s = sub.add_parser("merge", help="rebuild the COCO files from the label files in DIR")
    s.add_argument("dir")
    s.set_defaults(fn=_merge)
    s = sub.add_parser("sheet", help="contact sheet: images with masks, skeletons and P_S")
    s.add_argument("dir")
    s.add_argument("--out")
    s.add_argument("-n", type=int, default=6)
    s.add_argument("--sigma", type=float, default=12.0, help="σ of the NSPM shown, px (paper: 12)")
    s.set_defaults(fn=_sheet)
    s = sub.add_parser("field", help="a long strip of turf with nutsedge at known positions (simulator)")
    s.add_argument("--out", required=True)
    s.add_argument("--length-m", type=float, default=20.0)
    s.add_argument(
        "--width-m",
        type=float,
        default=0.7,
        help="across the strip (default: the bar's reach, wider than the camera's view)",
    )
    s.add_argument("--px-per-m", type=float, default=2000.0)
    s.add_argument("--density", type=float, default=4.0, help="plants per square metre")
    s.add_argument("--lighting", type=float, default=0.15, help="brightness variation along the strip")
    s.add_argument("--library", help="material library (default: procedural materials)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--appearance",
        default="paper",
        help="plants recoloured, scaled and overgrown, cast shadows, a white balance: a preset "
        "(paper = none, randomised, hard) or a TOML file with an [appearance] table",
    )
    s.set_defaults(fn=_field)
    s = sub.add_parser("demo", help="procedural library -> synthetic dataset -> contact sheet")
    s.add_argument("--out", default="runs/demo")
    s.add_argument("-n", type=int, default=12)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=_demo)
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args))
    except (LibraryError, DatasetError, ValueError, OSError) as exc:
        print(f"nutsedge synth {args.cmd}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
