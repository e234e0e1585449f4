"""The pose head's error in the units the action head sees: per object and axis, normalised.

x_dp3's condition noise (``interaction.translation_noise_std``, 0.05 by default) is in normalised
translation units: each axis min-max scaled to [-1, 1] over the dataset (a range under 2 cm widened to 2 cm,
``processing.adapt_pose_stats``). The pose head's error in centimetres does not say how it compares with
that noise, because one normalised unit is half an axis's range: 15.7 cm on one axis, 1 cm on another. This
script reads a ``lerobot-ximitator-pose-eval`` report (``pose_errors.json``, with its per-step predictions
and true poses) and the training dataset's ``meta/stats.json``, and prints the pose head's translation
error per object and axis in those units, for successful episodes, failed ones and all.

    .venv/bin/python benchmarks/pose_error_units.py --report=<cell>/oracle/pose_errors.json \\
        --stats=<dataset root>/meta/stats.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.pose import POSE_DIM
from lerobot_ximitator.processing import adapt_pose_stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--report", type=Path, required=True, help="pose_errors.json of lerobot-ximitator-pose-eval"
    )
    parser.add_argument("--stats", type=Path, required=True, help="meta/stats.json of the training dataset")
    args = parser.parse_args()

    raw = json.loads(args.stats.read_text())[OBJECT_POSE]
    stats = adapt_pose_stats({"min": torch.tensor(raw["min"]), "max": torch.tensor(raw["max"])})
    half_range = ((stats["max"] - stats["min"]) / 2).numpy()  # metres per normalised unit
    report = json.loads(args.report.read_text())
    print(f"report: {args.report}\nstats:  {args.stats}\nsummary: {json.dumps(report['summary'])}")
    for label, keep in (("successful", True), ("failed", False), ("all", None)):
        episodes = [e for e in report["episodes"] if keep is None or e["success"] == keep]
        if not episodes:
            continue
        err = np.concatenate([(np.array(e["pred"]) - np.array(e["true"])) / half_range for e in episodes])
        print(f"\n{label} episodes: {len(episodes)}, {len(err)} steps")
        for obj in range(err.shape[1] // POSE_DIM):
            xyz = slice(obj * POSE_DIM, obj * POSE_DIM + 3)
            rms = np.sqrt((err[:, xyz] ** 2).mean(axis=0))
            median = np.median(np.abs(err[:, xyz]), axis=0)
            span = [round(200 * float(h), 1) for h in half_range[xyz]]
            print(
                f"  object {obj}: axis range (cm) {span}; error in normalised units "
                f"per axis: rms {np.round(rms, 3).tolist()}, median |e| {np.round(median, 3).tolist()}"
            )


if __name__ == "__main__":
    main()
