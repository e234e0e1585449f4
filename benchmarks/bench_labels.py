"""Pose labels against the simulator's true poses: markers and depth tracking on three objects.

For each object, records scripted-expert RGB-D demos with an ArUco sticker on it
(``lerobot-ximitator-record --obs.depth=true --sticker.enabled=true``, which also writes the object's
mesh from the MuJoCo model), then labels them with ``lerobot-ximitator-label-poses --replace_existing=true``
by each method and reads the report's comparison with the poses it replaced (the simulator's). Errors
are over the frames the labeller measured (not the interpolated or held ones); ``over 1cm/5deg`` counts
measured frames that far off (a lost track that went unflagged).

Objects: MetaWorld door-open's door (4 cm marker, 640x480), Fetch pick-and-place's block (640x480),
MetaWorld shelf-place's block (1280x960: at 640x480 its 2.7 cm marker is ~10 px and not detected).

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_labels.py --episodes=3 \\
        --out=benchmarks/results/labels.txt
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_common import command, machine

BIN = Path(sys.executable).parent
CASES = {
    "door (MetaWorld door-open)": ["--task=door-open-v3", "--obs.cameras=[corner2]", "--obs.image_height=480", "--obs.image_width=640"],
    "block (Fetch pick_and_place)": ["--env=fetch", "--task=pick_and_place", "--obs.image_height=480", "--obs.image_width=640"],
    "block (MetaWorld shelf-place)": ["--task=shelf-place-v3", "--obs.cameras=[corner2]", "--obs.image_height=960", "--obs.image_width=1280"],
}  # fmt: skip
METHODS = ("marker", "track")


def run(args: list[str]) -> None:
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    out = subprocess.run(args, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument(
        "--max_gap", type=int, default=1000, help="fill every gap: the errors are on measured frames"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/labels.txt"))
    parser.add_argument("--only", default="", help="run the objects whose name contains this only")
    args = parser.parse_args()
    rows, raw = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, record_args in CASES.items():
            if args.only not in name:
                continue
            data = Path(tmp) / f"rec_{len(raw)}"
            run([str(BIN / "lerobot-ximitator-record"), *record_args, f"--num_episodes={args.episodes}", "--obs.depth=true",
                 "--sticker.enabled=true", "--dataset.image_mode=video", f"--dataset.root={data}",
                 "--dataset.repo_id=local/labels_bench", "--progress=false"])  # fmt: skip
            for method in METHODS:
                out = Path(tmp) / f"lab_{len(raw)}_{method}"
                run([str(BIN / "lerobot-ximitator-label-poses"), "--repo_id=local/labels_bench", f"--root={data}",
                     f"--method={method}", "--replace_existing=true", f"--max_gap={args.max_gap}", f"--output.root={out}",
                     "--output.repo_id=local/labelled", f"--report_dir={out}.report", "--progress=false"])  # fmt: skip
                report = json.loads((Path(f"{out}.report") / "report.json").read_text())
                measured = report.get("errors_vs_existing_measured") or {}
                frames = sum(o["frames"] for e in report["episodes"] for o in e["objects"])
                raw[f"{name} / {method}"] = report.get("errors_vs_existing_measured")
                rows.append(
                    f"{name:32s} {method:7s} {measured.get('frames', 0):4d}/{frames:<4d} "
                    f"{measured.get('median_mm', float('nan')):7.2f} {measured.get('p90_mm', float('nan')):7.2f} "
                    f"{measured.get('max_mm', float('nan')):7.2f} {measured.get('median_deg', float('nan')):6.2f} "
                    f"{measured.get('p90_deg', float('nan')):6.2f} {measured.get('max_deg', float('nan')):6.2f} "
                    f"{measured.get('over_1cm_or_5deg', 0):6d}"
                )
    header = (
        f"{'object':32s} {'method':7s} measured  med_mm  p90_mm  max_mm med_dg p90_dg max_dg over1cm/5deg"
    )
    text = "\n".join([f"# {command()}", f"# {machine()}", f"# {args.episodes} episodes per object, RGB as video",
                      "# (LeRobot's AV1), depth as LeRobot's 12-bit depth video", header, *rows, "",
                      json.dumps(raw, indent=1)])  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
