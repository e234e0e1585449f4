"""Write this folder's README from the calibration run's results (issue 20, step 1).

    python benchmarks/results/calibrate_metaworld/make_readme.py [<the run's output dir>]

With the output dir (``outputs/reproduce/calibrate_metaworld`` of the clone that ran it), it first copies
the runner's ``results.csv`` / ``.md`` / ``.png`` and each cell's ``result.json`` (as ``cells/<task>.json``).
"""

from __future__ import annotations

import csv
import shutil
import sys
from math import sqrt
from pathlib import Path

HERE = Path(__file__).resolve().parent
TASKS = {"assembly-v3": "hard", "hand-insert-v3": "hard", "pick-out-of-hole-v3": "hard", "pick-place-v3": "hard",
         "push-v3": "hard", "shelf-place-v3": "very hard", "disassemble-v3": "very hard",
         "stick-pull-v3": "very hard", "stick-push-v3": "very hard", "pick-place-wall-v3": "very hard"}  # fmt: skip


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson interval of k successes in n, in percent."""
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return 100 * (centre - half), 100 * (centre + half)


def copy_results(src: Path) -> None:
    for name in ("results.csv", "results.md", "results.png"):
        shutil.copy(src / name, HERE / name)
    (HERE / "cells").mkdir(exist_ok=True)
    for result in src.glob("cells/*/dp3/seed0/result.json"):
        shutil.copy(result, HERE / "cells" / f"{result.parts[-4]}.json")


def main() -> None:
    if len(sys.argv) > 1:
        copy_results(Path(sys.argv[1]))
    by_task = {r["task"]: r for r in csv.DictReader((HERE / "results.csv").open())}
    table = [
        "| task (paper group) | dp3 success, 50 episodes | 95% interval | in 25-75%? |",
        "|---|---|---|---|",
    ]
    mid = []
    for task, group in TASKS.items():
        if task not in by_task:
            table.append(f"| {task} ({group}) | not run yet | | |")
            continue
        n = int(by_task[task]["episodes"])
        k = round(float(by_task[task]["success"]) * n)
        lo, hi = wilson(k, n)
        in_range = 25 <= 100 * k / n <= 75
        if in_range:
            mid.append(task)
        table.append(f"| {task} ({group}) | {100 * k / n:.0f}% ({k}/{n}) | {lo:.0f}-{hi:.0f} | "
                     f"{'yes' if in_range else 'no'} |")  # fmt: skip
    done = len(by_task)
    status = "" if done == 10 else "; the runner resumes the rest with the same command"
    if len(mid) >= 2:
        remaining = (f"{', '.join(mid)} are in the mid range at 2000 steps: the comparison's second task "
                     f"can be {mid[1]} at the same budget.")  # fmt: skip
    elif done < 10:
        remaining = (f"the remaining {10 - done} tasks decide whether a second mid-range task exists at 2000 "
                     "steps, or whether the comparison needs a larger budget for its second task.")  # fmt: skip
    else:
        remaining = "a second task needs a larger budget."
    text = f"""# calibrate_metaworld: dp3 on the paper's hard and very hard MetaWorld tasks at the CPU budget

Issue 20, step 1: which tasks does dp3 solve in 25-75% of episodes at this machine's budget, so that
x_dp3 against dp3 can be told apart there. Protocol `configs/protocols/calibrate_metaworld.json`: per
task 10 scripted-expert demos (seed 0, 512-point clouds, preset `default`), dp3 trained 2000 steps at
batch 32 (lr 1e-4, 200 warm-up steps, EMA; the main job's budget when the protocol was written; the demo
run now trains 1000), evaluated by `lerobot-eval` on 50 episodes (env seeds 1000-1049, batch 5).
One training seed.

Command (a clean clone of commit 0296311, from its root; one thread per cell):

    HF_HUB_OFFLINE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \\
      .venv/bin/lerobot-ximitator-reproduce --protocol=calibrate_metaworld --jobs=2

Run 2026-12-17/18 on a 2-core AMD EPYC (no GPU, torch 2.11 CPU, lerobot 0.6.1), over several sessions,
each resuming the last (cells in progress when a session ended were restarted from nothing); the
later ones ran it with `--jobs=1`, beside the comparison protocol. {done} of 10 cells are done{status}. `wall_s` is per cell beside other work: not a speed measurement.
Files: `results.csv`, `results.md`, `results.png` (the runner's), `cells/<task>.json` (each cell's
result with its 50 per-episode successes, from its `eval_info.json`); this README is written by
`make_readme.py <the run's output dir>`, which copies those files first.

{chr(10).join(table)}

(Wilson intervals over the 50 episodes.)

{len(mid)} task{"s" if len(mid) != 1 else ""}{" so far" if done < 10 else ""} in 25-75%: {", ".join(mid) if mid else "none"}.
At this budget most of the hard tasks are barely learned; {remaining}
"""
    (HERE / "README.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
