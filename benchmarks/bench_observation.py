"""Time the shared MetaWorld observation builder per preset, and measure what its point clouds contain.

Run (CPU, headless)::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_observation.py --task=reach-v3 --n=200
    ... --presets=default,dp3          # only these presets (default: default,dp3_exact,dp3)
    ... --goal_stats=reach-v3,push-v3  # also count goal-marker and table-top points along expert episodes
    ... --record_episodes=10           # also time lerobot-ximitator-record (video) into a temporary folder
    ... --out=benchmarks/results/observation.txt   # also write the report there (with command, CPU, load)
    ... --build_only --presets=legacy,dp3         # only the median build() time per preset, one line each;
        # "legacy" = ObservationConfig() without a preset, so it also runs against older versions of the
        # package (PYTHONPATH=<old checkout>/src): the before/after comparison in benchmarks/results/

Timings, per preset (milliseconds per observation, mean over ``--n`` calls after a warm-up): RGB pass
and depth pass (two ``mujoco.Renderer`` passes, for reference), the single RGB+depth pass the builder
uses, unprojection + crop + goal-marker mask ("points"), sampling ("fps": farthest point sampling, with
the goal reservation if the preset has one), the whole ``build()``, then the env step with and without
observations and a 2-env ``SyncVectorEnv`` step.

Goal statistics, per task and preset: along the scripted expert's episode of each seed (every
``--every``-th step), how many of the P points lie on the goal marker (ground truth from MuJoCo's
segmentation rendering, independent of the builder's own goal mask), how many goal-marker pixels are
visible inside the crop, and how many of the P points are table top (world z < 0.005 m).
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

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_ximitator.envs.metaworld_sim import ObservationBuilder, make_metaworld_env, reset_metaworld_env
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv  # noqa: E402
from lerobot_ximitator.observation.config import ObservationConfig  # noqa: E402

TABLE_TOP_Z = 0.005
"""Points below this world height (m) are table top (its surface is z = 0)."""


def _ms(fn, n: int) -> float:
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e3


def _config(preset: str, args: argparse.Namespace) -> ObservationConfig:
    if preset == "legacy":  # older versions have no presets; their defaults are the default preset
        return ObservationConfig()
    overrides = {}
    if args.size is not None:
        overrides.update(image_height=args.size, image_width=args.size)
    if args.num_points is not None:
        overrides["num_points"] = args.num_points
    if args.use_rgb:
        overrides["use_rgb"] = True
    return ObservationConfig(preset=preset, **overrides)


def time_preset(task: str, cfg: ObservationConfig, n: int, out: list[str]) -> None:
    """Per-stage timings of one preset on ``task`` (seed 0, reset state)."""
    env = make_metaworld_env(task)
    reset_metaworld_env(env, 0)
    b = ObservationBuilder(env, task, cfg)
    b.build()
    rgb, depth = b.render_rgbd()
    cropped, on_goal = b.crop_and_mark(rgb, depth)
    goal = 0 if on_goal is None else int(on_goal.sum())
    out.append(
        f"  {cfg.image_height}x{cfg.image_width}, P={cfg.num_points}, {len(cropped)} points in the crop, "
        f"goal_points={cfg.goal_points} ({goal} goal-marker points in the crop)"
    )
    out.append(f"  rgb ms    {_ms(b.render_rgb, n):7.2f}   (mujoco.Renderer RGB pass)")
    out.append(f"  depth ms  {_ms(b.render_depth, n):7.2f}   (mujoco.Renderer depth pass)")
    out.append(f"  rgbd ms   {_ms(b.render_rgbd, n):7.2f}   (single pass used by build())")
    out.append(
        f"  points ms {_ms(lambda: b.crop_and_mark(rgb, depth), n):7.2f}   (unproject + crop + goal mask)"
    )
    out.append(f"  fps ms    {_ms(lambda: b.sample(cropped, on_goal), n):7.2f}   (sampling to P)")
    totals = []
    for _ in range(n):
        b.build()
        totals.append(b.timings_ms["total"])
    out.append(
        f"  total ms  {np.mean(totals):7.2f}   (build(): mj_forward + rgbd + points + fps + state/pose)"
    )
    b.close()
    env.close()

    xenv = XMetaWorldEnv(task, obs=cfg, episode_length=10**6, terminate_on_success=False)
    xenv.reset(seed=0)
    zero = np.zeros(4, dtype=np.float32)
    out.append(
        f"  env step ms {_ms(lambda: xenv.step(zero), n):7.2f}   (XMetaWorldEnv.step incl. observation)"
    )
    out.append(f"  raw step ms {_ms(lambda: xenv.mw_env.step(zero), n):7.2f}   (MetaWorld step only)")
    xenv.close()

    from lerobot_ximitator.envs.x_metaworld import create_x_metaworld_envs

    vec = create_x_metaworld_envs(task, n_envs=2, obs=cfg, episode_length=10**6)[task][0]
    vec.reset(seed=[0, 1])
    zeros = np.zeros((2, 4), dtype=np.float32)
    out.append(
        f"  vec2 step ms {_ms(lambda: vec.step(zeros), max(1, n // 2)):6.2f}   (SyncVectorEnv, batch 2)"
    )
    vec.close()


def build_median_ms(task: str, cfg: ObservationConfig, n: int) -> float:
    """Median wall time (ms) of ``n`` ``build()`` calls on the reset state of seed 0, after 20 warm-up calls.

    Uses only the builder API that older versions of the package have too.
    """
    env = make_metaworld_env(task)
    reset_metaworld_env(env, 0)
    b = ObservationBuilder(env, task, cfg)
    for _ in range(20):
        b.build()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        b.build()
        times.append(time.perf_counter() - t)
    b.close()
    env.close()
    return float(np.median(times)) * 1e3


def _goal_pixels_by_segmentation(b: ObservationBuilder) -> np.ndarray:
    """(H*W,) bool: pixels whose segmentation id is one of the task's goal-marker sites."""
    objid, objtype = b.render_segmentation()
    return (objtype == int(mujoco.mjtObj.mjOBJ_SITE)) & np.isin(objid, b.goal_site_ids())


def goal_stats(task: str, cfg: ObservationConfig, seeds: int, every: int) -> dict[str, np.ndarray]:
    """Per sampled state: goal points in the cloud, visible goal pixels in the crop, table-top points."""
    import metaworld.policies

    from lerobot_ximitator.envs.tasks import expert_policy_name

    rows = []
    for seed in range(seeds):
        env = XMetaWorldEnv(task, obs=cfg, terminate_on_success=False)
        policy = getattr(metaworld.policies, expert_policy_name(task))()
        obs, _ = env.reset(seed=seed)
        for t in range(env._max_episode_steps):
            if t % every == 0:
                b = env.builder
                _, depth = b.render_rgbd()
                pts, keep = b.crop_keep(depth)
                goal = _goal_pixels_by_segmentation(b) & keep
                goal_rows = {tuple(p) for p in pts[goal].astype(np.float32)}
                cloud = obs["point_cloud"][:, :3]
                on_goal = sum(tuple(p) in goal_rows for p in cloud)
                rows.append((on_goal, int(goal.sum()), int(np.sum(cloud[:, 2] < TABLE_TOP_Z))))
            obs, _, _, _, info = env.step(np.clip(policy.get_action(env.raw_obs), -1, 1))
            if info["is_success"]:
                break
        env.close()
    arr = np.asarray(rows)
    return {"goal": arr[:, 0], "visible": arr[:, 1], "table": arr[:, 2]}


def _fmt(x: np.ndarray) -> str:
    return f"{x.min():4d}-{x.max():4d} (mean {x.mean():6.1f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="assembly-v3")
    ap.add_argument("--n", type=int, default=200, help="repetitions per measurement")
    ap.add_argument("--presets", default="default,dp3_exact,dp3", help="comma-separated observation presets")
    ap.add_argument("--num_points", type=int, default=None, help="override the presets' P")
    ap.add_argument("--size", type=int, default=None, help="override the presets' image height = width")
    ap.add_argument("--use_rgb", action="store_true")
    ap.add_argument("--goal_stats", default="", help="comma-separated tasks for the goal-marker statistics")
    ap.add_argument("--seeds", type=int, default=10, help="goal statistics: seeds 0..seeds-1")
    ap.add_argument("--every", type=int, default=10, help="goal statistics: every this many steps")
    ap.add_argument(
        "--record_episodes", type=int, default=0, help="also time a recording of this many episodes"
    )
    ap.add_argument("--out", default=None, help="also write the report to this file")
    ap.add_argument("--build_only", action="store_true", help="print the median build() ms per preset, only")
    args = ap.parse_args()
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    if args.build_only:
        for preset in presets:
            print(
                f"{args.task} {preset} build_ms {build_median_ms(args.task, _config(preset, args), args.n):.3f}"
            )
        return

    out: list[str] = [
        f"command: {' '.join(shlex.quote(a) for a in ['python', *sys.argv])}",
        f"date: {datetime.now().isoformat(timespec='seconds')}, host CPU: {platform.processor() or platform.machine()}, "
        f"cores: {os.cpu_count()}, load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
        f"mujoco {mujoco.__version__}, numpy {np.__version__}",
    ]

    def emit(line: str) -> None:
        out.append(line)
        print(line, flush=True)

    for line in out:
        print(line)
    timings: dict[str, list[str]] = {}
    for preset in presets:
        cfg = _config(preset, args)
        emit(f"\n[timing] task {args.task}, preset {preset}")
        lines: list[str] = []
        time_preset(args.task, cfg, args.n, lines)
        timings[preset] = lines
        for line in lines:
            emit(line)

    for task in [t.strip() for t in args.goal_stats.split(",") if t.strip()]:
        for preset in presets:
            cfg = _config(preset, args)
            s = goal_stats(task, cfg, args.seeds, args.every)
            emit(
                f"\n[goal] {task}, preset {preset}: {len(s['goal'])} states (seeds 0-{args.seeds - 1}, every "
                f"{args.every} steps of the expert episode), P={cfg.num_points}"
            )
            emit(f"  points on the goal marker      {_fmt(s['goal'])}")
            emit(f"  goal-marker pixels in the crop {_fmt(s['visible'])}")
            emit(f"  table-top points (z < {TABLE_TOP_Z})  {_fmt(s['table'])}")
            missing = int(np.sum((s["goal"] < np.minimum(s["visible"], 16)) & (s["visible"] > 0)))
            emit(f"  states where fewer than min(16, visible) goal pixels are in the cloud: {missing}")

    if args.record_episodes:
        from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record

        for preset in presets:
            with tempfile.TemporaryDirectory() as tmp:
                rcfg = RecordConfig(
                    task=args.task,
                    num_episodes=args.record_episodes,
                    obs=_config(preset, args),
                    progress=False,
                    dataset=RecordDatasetConfig(repo_id="local/bench", root=str(Path(tmp) / "ds")),
                )
                emit(f"\n[record] preset {preset}\n{record(rcfg).format()}")

    emit(f"\nload average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
