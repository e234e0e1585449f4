"""Chunk by chunk, how far each policy's actions lie from the scripted expert's during the approach.

Reads the per-step series ``probe_door_rollout.py --out`` writes (gzipped or not), one file per policy, all
on the same env seeds. For each executed chunk c (steps 8c .. 8c + 7) whose door is still shut (no step
past 2 degrees: the approach, where every policy does the same job), the mean ``off_expert`` (RMS distance
of the executed translation from the expert's action in that state) over episodes; and, for each policy
after the first, its paired difference from the first on the episodes where both are still approaching,
with a 95% bootstrap interval over episodes (10,000 replicates) and the count of episodes where it is
the further from the expert.

    .venv/bin/python benchmarks/probes/door_chunks.py rise.json.gz x_rise.json.gz ...

``--behind`` takes an ``--expert_drives`` series (the expert's own states on the same seeds; every policy's
file of it is the same states) and adds how far each policy's hand lags the expert's at step 8.
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

import numpy as np

CHUNK = 8


def load(path: Path, series: str = "off_expert") -> dict[int, dict]:
    """A probe_door_rollout.py --out file (gzipped or not) by env seed; refused if it lacks ``series``."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        episodes = json.load(f)
    if any(series not in e for e in episodes):
        raise SystemExit(f"{path}: no {series} series (written before probe_door_rollout.py logged it)")
    return {e["seed"]: e for e in episodes}


def approach_chunk_means(episode: dict, n_chunks: int) -> list[float | None]:
    """Per chunk, the mean off_expert over its steps, or None once the door has turned (or the episode ended)."""
    out = []
    for c in range(n_chunks):
        off = episode["off_expert"][CHUNK * c : CHUNK * (c + 1)]
        angle = episode["angle_deg"][CHUNK * c : CHUNK * (c + 1)]
        out.append(float(np.mean(off)) if len(off) == CHUNK and max(angle) <= 2.0 else None)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "series", nargs="+", type=Path, help="probe_door_rollout.py --out files; the first is the reference"
    )
    ap.add_argument("--chunks", type=int, default=6)
    ap.add_argument(
        "--behind",
        type=Path,
        help="a --expert_drives series of the same env seeds: also print, per policy, how much further from "
        "the handle than the expert's its hand is at the start of chunk 1 (step 8), over episodes",
    )
    args = ap.parse_args()
    runs = {p.name.split(".")[0]: load(p) for p in args.series}
    names = list(runs)
    seeds = sorted(set.intersection(*(set(r) for r in runs.values())))
    means = {n: {s: approach_chunk_means(runs[n][s], args.chunks) for s in seeds} for n in names}
    rng = np.random.default_rng(0)
    for c in range(args.chunks):
        row = {"chunk": c, "steps": f"{CHUNK * c}-{CHUNK * c + CHUNK - 1}"}
        for n in names:
            vals = [means[n][s][c] for s in seeds if means[n][s][c] is not None]
            row[n] = {"mean": round(float(np.mean(vals)), 3) if vals else None, "episodes": len(vals)}
        ref = names[0]
        for n in names[1:]:
            both = [s for s in seeds if means[n][s][c] is not None and means[ref][s][c] is not None]
            if not both:
                continue
            d = np.array([means[n][s][c] - means[ref][s][c] for s in both])
            boot = rng.choice(d, size=(10_000, len(d))).mean(axis=1)
            row[f"{n} - {ref}"] = {
                "mean": round(float(d.mean()), 3),
                "interval": [round(float(x), 3) for x in np.quantile(boot, [0.025, 0.975])],
                "further_in": f"{int((d > 0).sum())} of {len(d)}",
            }
        print(json.dumps(row))
    if args.behind is not None:
        expert = load(args.behind)
        for n in names:
            lag = np.array([runs[n][s]["hand_to_handle_cm"][CHUNK] - expert[s]["hand_to_handle_cm"][CHUNK]
                            for s in seeds if s in expert])  # fmt: skip
            print(json.dumps({"policy": n, "step": CHUNK, "hand_behind_expert_cm": {
                "median": round(float(np.median(lag)), 2),
                "quartiles": [round(float(q), 2) for q in np.quantile(lag, [0.25, 0.75])],
                "episodes": len(lag)}}))  # fmt: skip


if __name__ == "__main__":
    main()
