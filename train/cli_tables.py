"""``nutsedge tables``: the paper's Tables I-II and template-count study on our data (section IV).

    nutsedge tables --size small|paper|smoke --out DIR [--only table1|table2|templates ...] [--resume]
    nutsedge tables --study my_study.toml --out DIR

Sizes (configs/tables_small/, configs/tables_paper/):
  smoke  a few 480x320 images, 2 steps per row: proves the plumbing in seconds (tests use it)
  small  this CPU, about an hour: 200 synthetic 1200x800 images, 320x213 input, light backbones
         in the paper's R50 / R101 roles, 150 steps per row (the time estimate is printed first)
  paper  the paper's setup for a GPU: R50/R101-FPN at 1200x800, 4750 synthetic images, 12 epochs

Every step is resumable: run again with --resume; finished rows are skipped and an interrupted
training continues from its checkpoint. Output: DIR/tables.txt, DIR/tables.json, DIR/templates.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="nutsedge tables", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--size", choices=("smoke", "small", "paper"), help="a shipped study configuration")
    which.add_argument("--study", help="a study TOML of your own (see configs/tables_small/study.toml)")
    p.add_argument("--out", required=True, help="output folder (data, runs, tables)")
    p.add_argument(
        "--only",
        nargs="+",
        choices=("table1", "table2", "templates"),
        help="only these parts (default: all three)",
    )
    p.add_argument("--resume", action="store_true", help="continue a folder that already has results")
    p.add_argument("--quiet", action="store_true", help="no per-step training progress line")
    a = p.parse_args(argv)

    from train.model.config import ConfigError
    from train.tables import PARTS, STUDY_FILES, TablesError, load_study, run_tables

    try:
        study = load_study(Path(a.study) if a.study else STUDY_FILES[a.size])
        run_tables(study, Path(a.out), only=tuple(a.only or PARTS), resume=a.resume, progress=not a.quiet)
    except (ConfigError, TablesError, ValueError, OSError, RuntimeError) as exc:
        print(f"nutsedge tables: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"nutsedge tables: interrupted; continue with --resume --out {a.out}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
