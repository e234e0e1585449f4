"""Two facts about LeRobot's own env types that shaped the recorder (docs/envs.md, docs/upstream.md).

1. A reused ``--env.type=metaworld`` env is not a function of its seed: ``reset(seed=s)`` in a new env
   against ``reset(seed=s)`` after another episode (40 steps of a fixed action). Reports the pixels
   that differ and the joint difference.
2. What a gym-aloha step costs: its own ``step`` (which renders three 480x640 cameras) against the
   recorder's (``LeRobotAlohaRecording.step``: the same physics, the ``top`` camera only), interleaved,
   median seconds per step.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_lerobot_envs.py \\
        --out=benchmarks/results/lerobot_envs.txt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_common import command, loadavg, machine


def metaworld_reset_history(task: str, seed: int) -> list[str]:
    from lerobot.envs.metaworld import MetaworldEnv

    fresh = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    a, _ = fresh.reset(seed=seed)
    reused = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    reused.reset(seed=seed - 1)
    for _ in range(40):
        reused._env.step(np.array([0.5, 0.5, -0.5, 1.0], np.float32))
    b, _ = reused.reset(seed=seed)
    diff = np.abs(a["pixels"].astype(int) - b["pixels"].astype(int))
    qpos = float(np.abs(fresh._env.data.qpos - reused._env.data.qpos).max())
    return [
        f"metaworld {task}, reset(seed={seed}) in a new env vs after a 40-step episode in the same env:",
        f"  pixels that differ: {int((diff.max(-1) > 0).sum())} of {diff.shape[0] * diff.shape[1]}, "
        f"largest difference {int(diff.max())}/255; max |qpos difference| {qpos:.3g}",
    ]


def aloha_step_cost(repeats: int) -> list[str]:
    from lerobot_ximitator.envs.aloha_expert import AlohaTransferCubeExpert
    from lerobot_ximitator.envs.lerobot_aloha import LeRobotAlohaRecording

    envs = {"gym-aloha step": LeRobotAlohaRecording("AlohaTransferCube-v0"),
            "recorder step": LeRobotAlohaRecording("AlohaTransferCube-v0")}  # fmt: skip
    steps = {
        "gym-aloha step": envs["gym-aloha step"].aloha_env.step,
        "recorder step": envs["recorder step"].step,
    }
    experts = {}
    for name, env in envs.items():
        env.reset(seed=0)
        experts[name] = AlohaTransferCubeExpert()
        experts[name].attach(env.sim)
    times: dict[str, list[float]] = {name: [] for name in envs}
    for k in range(repeats):
        order = list(envs) if k % 2 == 0 else list(envs)[::-1]
        for name in order:
            action = experts[name].get_action()
            start = time.perf_counter()
            steps[name](action)
            times[name].append(time.perf_counter() - start)
    med = {name: float(np.median(t)) for name, t in times.items()}
    lines = [f"gym-aloha transfer-cube, {repeats} interleaved steps each, median s/step:"]
    lines += [f"  {name}: {m:.3f}" for name, m in med.items()]
    lines.append(f"  recorder / gym-aloha: {med['recorder step'] / med['gym-aloha step']:.2f}x")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    lines = [f"# {command()}", f"# {machine()}", f"# load average at start: {loadavg()}", ""]
    lines += metaworld_reset_history("push-v3", 5) + [""] + aloha_step_cost(args.repeats)
    lines.append(f"# load average at end: {loadavg()}")
    print("\n".join(lines))
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
