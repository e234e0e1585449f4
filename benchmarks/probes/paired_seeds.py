"""Paired difference of two variants over training seeds and episodes, from committed cells of any protocols.

The runner's ``results.md`` compares variants of one protocol; this compares cells of two (the same
task, training seeds, demos and evaluation episodes), with the same two-level bootstrap
(``lerobot_ximitator.stats.paired_bootstrap``: seeds, then episodes within each seed).

    .venv/bin/python benchmarks/probes/paired_seeds.py n_sweep:N=4 compare_metaworld:dp3 \\
        --task=stick-push-v3 --seeds=0,1,2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_ximitator.stats import paired_bootstrap

RESULTS = Path(__file__).resolve().parents[1] / "results"


def successes(spec: str, task: str, seeds: list[int]) -> np.ndarray:
    """(S, E) 0/1 successes of ``<protocol>:<variant>``'s committed cells of ``seeds``."""
    protocol, variant = spec.split(":", 1)
    rows = []
    for seed in seeds:
        cell = RESULTS / protocol / "cells" / f"{task}_{variant}_seed{seed}.json"
        if not cell.is_file():
            raise SystemExit(f"{cell} is not committed")
        rows.append(json.loads(cell.read_text())["successes"])
    return np.asarray(rows, dtype=np.float64) * 100


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", help="<protocol>:<variant>")
    parser.add_argument("b", help="<protocol>:<variant>")
    parser.add_argument("--task", required=True)
    parser.add_argument("--seeds", required=True, help="comma-separated training seeds")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    d = paired_bootstrap(successes(args.a, args.task, seeds), successes(args.b, args.task, seeds))
    per_seed = ", ".join(f"{x:+.0f}" for x in d.per_seed)
    print(f"{args.task}, seeds {seeds}: {args.a} - {args.b} = {d.interval.mean:+.1f} points "
          f"[{d.interval.low:+.1f}, {d.interval.high:+.1f}], P(>0) = {d.prob_positive:.2f} (per seed {per_seed})")  # fmt: skip


if __name__ == "__main__":
    main()
