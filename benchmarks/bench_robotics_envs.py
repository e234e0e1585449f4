"""Time the Adroit and Fetch envs (x_adroit, x_fetch) and their recorders, next to MetaWorld; count the
Adroit door expert's successes.

Run (CPU, headless)::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_robotics_envs.py --n=200 \\
        --out=benchmarks/results/robotics_envs.txt

Per task (milliseconds, median over ``--n`` calls after a warm-up, one env, observation preset of its
family, 512 points, no extra cameras): the simulator's own ``step`` without any observation, the
observation builder's ``build()`` split into ``render`` (one RGB+depth pass), ``points`` (unprojection
and crop), ``fps`` (farthest point sampling) and ``total``, and ``XRoboticsEnv.step`` (simulator step +
observation). MetaWorld ``reach-v3`` (``x_metaworld``, preset ``default``) is timed the same way in the
same run, so the ratios are comparable on a noisy machine (section ``envs``). Then
``lerobot-ximitator-record --env=fetch`` (both tasks) and ``--env=adroit --task=door`` (Python API,
``--record_episodes`` episodes per task, images off and video) into a temporary folder: kept frames per
wall-clock second, including rejected attempts, dataset writing and finalize (section ``recorder``).
Section ``expert``: the Adroit door expert on ``--expert_seeds`` reset seeds (from 1000), successes and
the hinge angle reached by the failures. ``--sections`` picks sections (default all).
``--figure=docs/images/robotics_envs.png`` also draws each task's image and point cloud.

The Adroit door expert and its recorder were added later than the rest, and measured with::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_robotics_envs.py \
        --sections=recorder,expert --out=benchmarks/results/robotics_recorders.txt
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from lerobot_ximitator.envs.robotics_tasks import ROBOTICS_TASKS  # noqa: E402
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv  # noqa: E402
from lerobot_ximitator.envs.x_robotics import XRoboticsEnv  # noqa: E402
from lerobot_ximitator.observation.config import ObservationConfig  # noqa: E402


def _median_ms(fn, n: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def time_env(label: str, env, n: int) -> str:
    """One line: sim step, build() parts, env step (ms)."""
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low = 0.2 * np.ones(env.action_space.shape, np.float32)
    action = lambda: rng.uniform(-low, low).astype(np.float32)  # noqa: E731 (small moves: stay in view)
    sim_step = _median_ms(lambda: env.sim.step(action()), n)
    env.reset(seed=0)
    parts = {k: [] for k in ("render", "points", "fps", "total")}
    for i in range(n + 5):
        env.builder.build()
        if i >= 5:
            for k in parts:
                parts[k].append(env.builder.timings_ms[k])
    env_step = _median_ms(lambda: env.step(action()), n)
    med = {k: float(np.median(v)) for k, v in parts.items()}
    return (
        f"{label:<22} {sim_step:8.2f} {med['render']:8.2f} {med['points']:8.2f} {med['fps']:8.2f} "
        f"{med['total']:8.2f} {env_step:8.2f}"
    )


def time_recorder(family: str, task: str, episodes: int, image_mode: str) -> str:
    from lerobot_ximitator.data.recorder import RECORD_CONFIGS, RecordDatasetConfig, record

    with tempfile.TemporaryDirectory() as tmp:
        cfg = RECORD_CONFIGS[family](
            task=task,
            num_episodes=episodes,
            seed=0,
            progress=False,
            dataset=RecordDatasetConfig(
                repo_id="local/bench", root=str(Path(tmp) / "ds"), image_mode=image_mode
            ),
        )
        s = record(cfg)
    return (
        f"record --env={family:<6} --task={task:<15} image_mode={image_mode:<6} kept {sum(s.kept.values())} "
        f"rejected {sum(s.rejected.values())}: {s.frames} frames in {s.wall_s:6.1f} s = {s.frames_per_s:6.1f} frames/s"
    )


def count_expert_successes(seeds: int) -> str:
    """The Adroit door expert from reset seeds 1000.. (the recorder's loop, without recording)."""
    from lerobot_ximitator.envs.adroit_expert import AdroitDoorExpert
    from lerobot_ximitator.envs.robotics_tasks import robotics_task

    env = XRoboticsEnv(
        robotics_task("adroit", "door"),
        obs=ObservationConfig(preset="adroit", num_points=32),
        terminate_on_success=False,
    )
    expert, wins, misses = AdroitDoorExpert(), 0, []
    for seed in range(1000, 1000 + seeds):
        env.reset(seed=seed)
        hinge = env.sim.model.joint("door_hinge").qposadr[0]
        expert.reset()
        expert.attach(env.sim)
        best = 0.0
        for _ in range(env._max_episode_steps):
            _, _, _, _, info = env.step(expert.get_action(env.raw_obs))
            best = max(best, float(env.sim.data.qpos[hinge]))
            if info["is_success"]:
                wins += 1
                break
        else:
            misses.append(round(best, 2))
    env.close()
    return (
        f"Adroit door expert: {wins} of {seeds} seeds (1000-{999 + seeds}) open the door past 1.35 rad; "
        f"the others' largest hinge angle (rad): {misses}"
    )


def figure(path: str) -> None:
    """Per Adroit / Fetch task (seed 0, after 3 zero actions): the RGB image, the point cloud seen from
    above (x-y) and from the side (x-z), with the true target positions as red crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [task for table in ROBOTICS_TASKS.values() for task in table.values()]
    fig, axes = plt.subplots(len(tasks), 3, figsize=(9, 3 * len(tasks)), squeeze=False)
    for row, task in zip(axes, tasks, strict=True):
        env = XRoboticsEnv(task, obs=ObservationConfig(preset=task.family))
        env.reset(seed=0)
        for _ in range(3):
            obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        pc, poses = obs["point_cloud"], info["object_pose"].reshape(-1, 9)
        row[0].imshow(obs["pixels"])
        row[0].set_title(f"x_{task.family} {task.name}: {env.obs_config.camera_name}", fontsize=8)
        row[0].axis("off")
        for ax, (i, j, name) in zip(row[1:], [(0, 1, "x-y"), (0, 2, "x-z")], strict=True):
            ax.scatter(pc[:, i], pc[:, j], s=1, c=pc[:, 2], cmap="viridis")
            ax.scatter(poses[:, i], poses[:, j], c="r", marker="x", s=60)
            ax.set_title(f"{len(pc)} points, {name} (m)", fontsize=8)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
        env.close()
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200, help="calls per measurement")
    ap.add_argument("--record_episodes", type=int, default=20, help="recorder: episodes per task")
    ap.add_argument("--expert_seeds", type=int, default=200, help="Adroit door expert: seeds to try")
    ap.add_argument("--sections", default="envs,recorder,expert", help="comma-separated sections to run")
    ap.add_argument("--out", default=None, help="also write the report to this file")
    ap.add_argument(
        "--figure", default=None, help="also draw each task's image and point cloud into this PNG"
    )
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    if args.figure:
        figure(args.figure)
    lines: list[str] = []

    def emit(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    emit(f"# {Path(__file__).name}, {datetime.now().isoformat(timespec='seconds')}")
    emit(f"# command: MUJOCO_GL=egl HF_HUB_OFFLINE=1 python {shlex.join(sys.argv)}")
    emit(
        f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()}"
    )
    if "envs" in sections:
        emit("# ms, median of n calls; 128x128 render, 512 points, each family's preset")
        emit(
            f"{'env / task':<22} {'sim_step':>8} {'render':>8} {'points':>8} {'fps':>8} {'build':>8} {'env_step':>8}"
        )
        env = XMetaWorldEnv("reach-v3", obs=ObservationConfig())
        emit(time_env("x_metaworld reach-v3", env, args.n))
        env.close()
        for family, table in ROBOTICS_TASKS.items():
            for name, task in table.items():
                env = XRoboticsEnv(task, obs=ObservationConfig(preset=family))
                emit(time_env(f"x_{family} {name}", env, args.n))
                env.close()
        emit("")
    if "recorder" in sections:
        for family, task in [("fetch", "push"), ("fetch", "pick_and_place"), ("adroit", "door")]:
            for mode in ("none", "video"):
                emit(time_recorder(family, task, args.record_episodes, mode))
        emit("")
    if "expert" in sections:
        emit(count_expert_successes(args.expert_seeds))
    emit(f"# load at the end {os.getloadavg()}")
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
