"""The ALOHA scripted experts' own success rate (lerobot_ximitator.envs.aloha_expert), over many seeds.

Each seed: gym-aloha's env as ``lerobot-eval --env.type=aloha`` makes it, ``reset(seed=s)``, the expert
for up to 400 steps (LeRobot's ``episode_length``). Success is gym-aloha's (reward 4). The simulation
steps without rendering (``envs.lerobot_aloha.step_physics``: the same physics as the env's ``step``,
which also renders three 640x480 cameras; a test checks the states match). The transfer-cube expert's
one tuned number (``left_height``) was chosen on seeds 0-29; ``--first_seed=100`` measures on seeds it
was not chosen on. Reports success per task,
the steps to success and the failed seeds (the recorder skips those: only successful demos are kept).

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_aloha_experts.py --seeds=100 \\
        --out=benchmarks/results/aloha_experts.txt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_common import command, machine

from lerobot_ximitator.envs.aloha_expert import ALOHA_EXPERTS
from lerobot_ximitator.envs.lerobot_aloha import SUCCESS_REWARD, LeRobotAlohaRecording, step_physics


def run_seed(task: str, seed: int, steps: int) -> tuple[int | None, int]:
    """(step of the first success or None, the best reward reached)."""
    env = LeRobotAlohaRecording(task)
    env.aloha_env.reset(seed=seed)
    expert = ALOHA_EXPERTS[task]()
    expert.attach(env.sim)
    best = 0
    for t in range(steps):
        reward = step_physics(env.aloha_env, expert.get_action())
        best = max(best, int(reward))
        if reward == SUCCESS_REWARD:
            return t, best
    return None, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--first_seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--tasks", default=",".join(ALOHA_EXPERTS))
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    lines = [f"# {command()}", f"# {machine()}", ""]
    for task in args.tasks.split(","):
        start = time.perf_counter()
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        results = [run_seed(task, seed, args.steps) for seed in seeds]
        wall = time.perf_counter() - start
        done = [t for t, _ in results if t is not None]
        failed = {seed: best for seed, (t, best) in zip(seeds, results, strict=True) if t is None}
        lines += [
            f"{task}: {len(done)}/{args.seeds} successful (seeds {seeds[0]}-{seeds[-1]}, at most {args.steps} steps)",
            f"  steps to success: median {np.median(done):.0f}, max {max(done)}" if done else "  no success",
            f"  failed seeds (best reward reached, of 4): {failed}",
            f"  {wall:.0f} s wall",
            "",
        ]
        print("\n".join(lines[-5:]), flush=True)
    if args.out:
        Path(args.out).write_text("\n".join(lines))


if __name__ == "__main__":
    main()
