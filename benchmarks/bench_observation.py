"""Time the shared MetaWorld observation builder, the eval env step, and (optionally) the recorder.

Run (CPU, headless)::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_observation.py --task=assembly-v3 --n=200
    ... --record_episodes=10   # also time lerobot-ximitator-record (video) into a temporary folder

Prints per-observation milliseconds: RGB pass and depth pass (two mujoco.Renderer passes, for
reference), the single RGB+depth pass the builder uses, unprojection+crop ("points"), farthest point
sampling ("fps"), and the whole ``build()``; then the env step with and without observations.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

from lerobot_ximitator.envs.observation import (  # noqa: E402
    ObservationBuilder,
    make_metaworld_env,
    reset_metaworld_env,
    sample_points,
)
from lerobot_ximitator.envs.observation_config import ObservationConfig  # noqa: E402
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv  # noqa: E402


def _ms(fn, n: int) -> float:
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="assembly-v3")
    ap.add_argument("--n", type=int, default=200, help="repetitions per measurement")
    ap.add_argument("--num_points", type=int, default=512)
    ap.add_argument("--size", type=int, default=128, help="image height = width")
    ap.add_argument("--use_rgb", action="store_true")
    ap.add_argument(
        "--record_episodes", type=int, default=0, help="also time a recording of this many episodes"
    )
    args = ap.parse_args()

    cfg = ObservationConfig(
        image_height=args.size, image_width=args.size, num_points=args.num_points, use_rgb=args.use_rgb
    )
    env = make_metaworld_env(args.task)
    reset_metaworld_env(env, 0)
    b = ObservationBuilder(env, args.task, cfg)
    b.build()
    rgb, depth = b.render_rgbd()
    pts = b.points_from_rgbd(rgb, depth)
    print(
        f"task {args.task}, {args.size}x{args.size}, P={args.num_points}, {len(pts)} points in the crop box"
    )
    print(f"rgb ms    {_ms(b.render_rgb, args.n):7.2f}   (mujoco.Renderer RGB pass)")
    print(f"depth ms  {_ms(b.render_depth, args.n):7.2f}   (mujoco.Renderer depth pass)")
    print(f"rgbd ms   {_ms(b.render_rgbd, args.n):7.2f}   (single pass used by build())")
    print(f"points ms {_ms(lambda: b.points_from_rgbd(rgb, depth), args.n):7.2f}   (unproject + crop)")
    print(f"fps ms    {_ms(lambda: sample_points(pts, cfg.num_points, cfg.fps_bucket_height), args.n):7.2f}")
    totals = []
    for _ in range(args.n):
        b.build()
        totals.append(b.timings_ms["total"])
    print(f"total ms  {np.mean(totals):7.2f}   (build(): mj_forward + rgbd + points + fps + state/pose)")
    b.close()

    xenv = XMetaWorldEnv(args.task, obs=cfg, episode_length=10**6, terminate_on_success=False)
    xenv.reset(seed=0)
    zero = np.zeros(4, dtype=np.float32)
    print(f"env step ms {_ms(lambda: xenv.step(zero), args.n):7.2f}   (XMetaWorldEnv.step incl. observation)")
    print(f"raw step ms {_ms(lambda: xenv.mw_env.step(zero), args.n):7.2f}   (MetaWorld step only)")
    xenv.close()

    from lerobot_ximitator.envs.x_metaworld import create_x_metaworld_envs

    vec = create_x_metaworld_envs(args.task, n_envs=2, obs=cfg, episode_length=10**6)[args.task][0]
    vec.reset(seed=[0, 1])
    zeros = np.zeros((2, 4), dtype=np.float32)
    print(f"vec2 step ms {_ms(lambda: vec.step(zeros), args.n // 2):6.2f}   (SyncVectorEnv, batch 2)")
    vec.close()

    if args.record_episodes:
        from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record

        with tempfile.TemporaryDirectory() as tmp:
            rcfg = RecordConfig(
                task=args.task,
                num_episodes=args.record_episodes,
                obs=cfg,
                progress=False,
                dataset=RecordDatasetConfig(repo_id="local/bench", root=str(Path(tmp) / "ds")),
            )
            s = record(rcfg)
            print(s.format())


if __name__ == "__main__":
    main()
