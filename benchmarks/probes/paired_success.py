"""Success of two runs on the same env seeds, paired: counts and the difference with its interval.

Each argument is a cell's ``result.json`` (its ``successes``, in env-seed order) or a per-step series that
``probe_door_rollout.py --out`` writes (each episode's ``success``, sorted by env seed). Prints, for A - B,
the episodes both / only A / only B succeed on and the difference in points with its 95% interval
(``lerobot_ximitator.stats.paired_bootstrap`` over the episodes, one training seed, 10,000 replicates).

    .venv/bin/python benchmarks/probes/paired_success.py A.json[.gz] B.json[.gz]
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

import numpy as np

from lerobot_ximitator.stats import paired_bootstrap


def successes(path: Path) -> np.ndarray:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        data = json.load(f)
    if isinstance(data, dict):  # a cell's result.json
        return np.asarray(data["successes"], dtype=int)
    return np.asarray([int(e["success"]) for e in sorted(data, key=lambda e: e["seed"])], dtype=int)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    a, b = successes(args.a), successes(args.b)
    if a.shape != b.shape:
        raise SystemExit(f"{args.a} has {len(a)} episodes, {args.b} {len(b)}: not the same env seeds")
    d = paired_bootstrap(a[None], b[None])
    print(json.dumps({
        "a": args.a.name, "b": args.b.name, "episodes": len(a), "a_successes": int(a.sum()),
        "b_successes": int(b.sum()), "both": int((a & b).sum()), "only_a": int((a & (1 - b)).sum()),
        "only_b": int((b & (1 - a)).sum()),
        "a_minus_b_points": round(100 * d.interval.mean, 1),
        "interval": [round(100 * d.interval.low, 1), round(100 * d.interval.high, 1)],
    }))  # fmt: skip


if __name__ == "__main__":
    main()
