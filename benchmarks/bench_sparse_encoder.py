"""Cost of the pure-PyTorch sparse encoder (RISE's ResNet14 with ME semantics) on the CPU.

Run (CPU, headless)::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_sparse_encoder.py
    ... --threads=1                 # torch thread counts to run, comma-separated (default: 1,2)
    ... --batch=8 --repeats=5       # clouds per call, timed calls per row (after one warm-up)
    ... --synthetic                 # synthetic table + objects clouds instead of MetaWorld renders
    ... --out=PATH                  # results file (default benchmarks/results/sparse_encoder.txt; "" = none)

Clouds: one observation per MetaWorld task (seed 0, reset state) from the project's observation builder
(default preset: world-frame crop, farthest point sampling to P points, xyz only), 8 tasks = a batch of 8;
if MetaWorld cannot render here, synthetic clouds (table top 1.2 x 0.7 m + a box + a cylinder). The output
says which. Rows: paper widths (64..512, d = 512) and the CPU preset (32..256, d = 256), P = 512 and
1024 points. Columns, in milliseconds per cloud (wall clock, median of the repeats, with the min):

* ``fwd B=1``: eval mode, no grad, one cloud per call (policy inference),
* ``fwd B=n``: eval mode, no grad, a batch of n clouds per call, divided by n,
* ``fwd+bwd B=n``: train mode (batch-norm statistics), forward + backward of a scalar loss on the
  tokens, divided by n (the optimiser step is not included),

then active voxels per cloud at tensor strides 1..32 (mean over the batch) and tokens per cloud
(mean / max; at most ``max_tokens`` = 100 are kept).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import time
from datetime import UTC, datetime
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from bench_common import REPO, command, loadavg, machine  # noqa: E402

from lerobot_ximitator.encoders.sparse import CPU_PLANES, PAPER_PLANES, SparseEncoder  # noqa: E402

TASKS = (
    "pick-place-v3",
    "push-v3",
    "reach-v3",
    "door-open-v3",
    "drawer-open-v3",
    "button-press-v3",
    "assembly-v3",
    "stick-pull-v3",
)
CONFIGS = {"paper (64..512, d 512)": (PAPER_PLANES, 512), "cpu (32..256, d 256)": (CPU_PLANES, 256)}


def metaworld_clouds(num_points: int, batch: int) -> torch.Tensor:
    """(batch, P, 3) world-frame clouds, one per task of TASKS (cycled), seed 0."""
    from lerobot_ximitator.envs.metaworld_sim import (
        ObservationBuilder,
        make_metaworld_env,
        reset_metaworld_env,
    )
    from lerobot_ximitator.observation.config import ObservationConfig

    clouds = []
    for i in range(batch):
        task = TASKS[i % len(TASKS)]
        env = make_metaworld_env(task)
        try:
            reset_metaworld_env(env, i // len(TASKS))
            builder = ObservationBuilder(env, task, ObservationConfig(num_points=num_points))
            try:
                clouds.append(torch.from_numpy(builder.build()["point_cloud"][:, :3].copy()))
            finally:
                builder.close()
        finally:
            env.close()
    return torch.stack(clouds)


def synthetic_clouds(num_points: int, batch: int, seed: int = 0) -> torch.Tensor:
    """(batch, P, 3): table top (1.2 x 0.7 m, z = 0) 60 %, a box 25 %, a cylinder 15 %, random placement."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(batch):
        n_box, n_cyl = num_points // 4, num_points * 3 // 20
        n_tab = num_points - n_box - n_cyl
        table = torch.rand(n_tab, 3, generator=g) * torch.tensor([1.2, 0.7, 0.0]) - torch.tensor(
            [0.6, 0.0, 0.0]
        )
        c_box = torch.rand(2, generator=g) * torch.tensor([0.8, 0.4]) + torch.tensor([-0.4, 0.15])
        box = torch.rand(n_box, 3, generator=g) * torch.tensor([0.08, 0.08, 0.12])
        box[:, :2] += c_box
        c_cyl = torch.rand(2, generator=g) * torch.tensor([0.8, 0.4]) + torch.tensor([-0.4, 0.15])
        ang = torch.rand(n_cyl, generator=g) * 2 * torch.pi
        cyl = torch.stack([0.03 * ang.cos(), 0.03 * ang.sin(), torch.rand(n_cyl, generator=g) * 0.2], 1)
        cyl[:, :2] += c_cyl
        out.append(torch.cat([table, box, cyl])[torch.randperm(num_points, generator=g)])
    return torch.stack(out)


def cell(times: list[float], div: int) -> str:
    """'median (min)' milliseconds per cloud."""
    return f"{statistics.median(times) * 1e3 / div:7.1f} ({min(times) * 1e3 / div:5.1f})"


def timed(fn, repeats: int) -> list[float]:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--points", default="512,1024")
    parser.add_argument("--synthetic", action="store_true")
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/sparse_encoder.txt"))
    args = parser.parse_args()
    threads = [int(v) for v in args.threads.split(",")]
    machine_info = machine()  # before the thread count changes: torch's default
    load_start, t_start = loadavg(), time.perf_counter()

    source = "synthetic table + box + cylinder clouds (1.2 x 0.7 m workspace)"
    clouds: dict[int, torch.Tensor] = {}
    for p in (int(v) for v in args.points.split(",")):
        if not args.synthetic:
            try:
                clouds[p] = metaworld_clouds(p, args.batch)
                source = f"MetaWorld renders (ObservationBuilder, default preset, seed 0): {', '.join(TASKS[: args.batch])}"
                continue
            except Exception as exc:  # no renderer / MetaWorld here: fall back, and say so
                source = (
                    f"synthetic table + box + cylinder clouds (MetaWorld failed: {type(exc).__name__}: {exc})"
                )
                args.synthetic = True
        clouds[p] = synthetic_clouds(p, args.batch)

    header = f"{'config':<24}{'thr':>4}{'P':>6}{'fwd B=1':>16}{'fwd B=' + str(args.batch):>16}{'fwd+bwd B=' + str(args.batch):>18}"
    header += f"   {'voxels/cloud at stride 1/2/4/8/16/32':<38}{'tokens':>12}"
    rows = []
    for thr, (name, (widths, dim)), (p, pts) in itertools.product(threads, CONFIGS.items(), clouds.items()):
        torch.set_num_threads(thr)
        torch.manual_seed(0)
        enc = SparseEncoder(in_channels=3, widths=widths, out_dim=dim, max_tokens=100)
        enc.eval()
        with torch.no_grad():
            one = timed(lambda pts=pts, enc=enc: enc(pts[:1]), args.repeats)
            batch = timed(lambda pts=pts, enc=enc: enc(pts), args.repeats)
            stats = enc.encode(pts)
        enc.train()

        def step(pts=pts, enc=enc) -> None:
            enc.zero_grad(set_to_none=True)
            tokens, pos, mask = enc(pts)
            (tokens.square().mean() + (tokens * pos).mean()).backward()

        train = timed(step, args.repeats)
        n = len(pts)
        vox = "/".join(f"{v.float().mean().item():.0f}" for v in stats.sites_per_stride.values())
        tok = f"{stats.num_tokens.float().mean().item():.0f} / {int(stats.num_tokens.max())}"
        rows.append(
            f"{name:<24}{thr:>4}{p:>6}{cell(one, 1):>16}{cell(batch, n):>16}{cell(train, n):>18}   {vox:<38}{tok:>12}"
        )
        print(rows[-1], flush=True)

    lines = [
        "Sparse encoder (pure PyTorch, ME semantics; RISE ResNet14 + tokens + PE), CPU",
        f"command: {command()}",
        f"date:    {datetime.now(UTC).isoformat(timespec='seconds')}",
        f"machine: {machine_info} (each row sets its own: thr)",
        f"clouds:  {source}; batch {args.batch}, xyz only, 5 mm voxels",
        f"timing:  ms per cloud, median (min) of {args.repeats} calls after 1 warm-up; fwd = eval + no_grad; "
        "fwd+bwd = train mode, forward + backward (no optimiser step)",
        "",
        header,
        *rows,
        "",
        f"wall time {time.perf_counter() - t_start:.0f} s; load average at start {load_start}, at end {loadavg()} "
        "(other processes share the cores: distrust rows whose median and min disagree widely)",
    ]
    report = "\n".join(lines)
    print("\n" + report)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(report + "\n")
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
