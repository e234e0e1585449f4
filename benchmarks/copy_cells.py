"""Copy a protocol run's finished cells into ``benchmarks/results/<protocol>/`` and remake its tables.

The long protocols run in the background from a clean clone of a fixed commit (so later edits do not mix
in); this is how their cells reach the repository: each ``<run>/cells/<task>/<variant>/seed<N>/result.json``
becomes ``benchmarks/results/<protocol>/cells/<task>_<variant>_seed<N>.json``, the run's ``protocol.json``
is copied beside them, and ``results.csv`` / ``results.md`` / ``results.png`` are made again from every cell
there by this repository's report code (``lerobot_ximitator.cli.reproduce_report``), in the protocol's
cell order.

    .venv/bin/python benchmarks/copy_cells.py --protocol=compare_metaworld \\
        --run=<clone>/outputs/reproduce/compare_metaworld

``--restore`` goes the other way: it writes the committed cells into a new run's output_dir (with the
committed ``protocol.json``), so a run whose folder was lost resumes where the repository stands instead of
training finished cells again. It refuses a folder that already has cells. Restored cells carry no
checkpoint: a ``checkpoint_of`` variant whose source cell is restored cannot be evaluated from it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from lerobot_ximitator.cli.reproduce import Runner, parse_config
from lerobot_ximitator.cli.reproduce_report import write_tables

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", required=True, help="a protocol name of configs/protocols/")
    parser.add_argument("--run", type=Path, help="the run's output_dir (leave out to only remake the tables)")
    parser.add_argument("--restore", action="store_true",
                        help="write the committed cells into --run (a new output_dir) instead")  # fmt: skip
    args = parser.parse_args()
    if args.restore:
        if args.run is None:
            raise SystemExit("--restore needs --run=<the new run's output_dir>")
        restore(args.protocol, args.run)
        return

    dst = RESULTS / args.protocol
    (dst / "cells").mkdir(parents=True, exist_ok=True)
    if args.run is not None:
        if not (args.run / "cells").is_dir():
            raise SystemExit(f"{args.run} has no cells/: pass the runner's output_dir")
        if (args.run / "protocol.json").is_file():
            shutil.copyfile(args.run / "protocol.json", dst / "protocol.json")
        for result in sorted((args.run / "cells").glob("*/*/seed*/result.json")):
            task, variant, seed = result.parts[-4:-1]
            shutil.copyfile(result, dst / "cells" / f"{task}_{variant}_{seed}.json")

    with tempfile.TemporaryDirectory() as scratch:  # the runner's output_dir is not used: no cell runs
        cfg = parse_config([f"--protocol={args.protocol}", f"--output_dir={scratch}"])
        cells = Runner(cfg).cells
    rows = []
    for cell in cells:
        path = dst / "cells" / f"{cell.task}_{cell.variant.name}_seed{cell.seed}.json"
        if path.is_file():
            rows.append(json.loads(path.read_text()))
    write_tables(rows, cfg, dst)
    print(f"{args.protocol}: {len(rows)} of {len(cells)} cells in {dst}")


def restore(protocol: str, run: Path) -> None:
    """Committed ``cells/<task>_<variant>_seed<N>.json`` -> ``<run>/cells/<task>/<variant>/seed<N>/result.json``."""
    src = RESULTS / protocol
    if not (src / "protocol.json").is_file():
        raise SystemExit(f"{src} has no protocol.json: nothing of {protocol!r} is committed to restore")
    if (run / "cells").is_dir() and any((run / "cells").iterdir()):
        raise SystemExit(f"{run}/cells exists and is not empty: --restore only fills a new output_dir")
    saved = json.loads((src / "protocol.json").read_text())
    restored = 0
    for task in saved["tasks"]:
        for variant in saved["variants"]:
            for seed in saved["seeds"]:
                cell = src / "cells" / f"{task}_{variant['name']}_seed{seed}.json"
                if not cell.is_file():
                    continue
                dst = run / "cells" / task / variant["name"] / f"seed{seed}"
                dst.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(cell, dst / "result.json")
                restored += 1
    shutil.copyfile(src / "protocol.json", run / "protocol.json")
    print(f"{protocol}: {restored} committed cells restored into {run}")


if __name__ == "__main__":
    main()
