"""Where a training step goes: x_dp3, x_rise and x_act at their CPU sizes, by stage, against the machine's peak.

For each policy (the sizes and batches of ``bench_x_dp3.py``, ``bench_x_rise.py`` (CPU preset) and
``bench_x_act.py``: batch 64, 32 and 32), one training step as lerobot-train runs it -- zero_grad,
forward, backward, gradient clipping, AdamW step, then ``policy.update()`` (the EMA, where the policy has
one) -- timed by stage with wall-clock wrappers:

* ``data``: one batch from a 0-worker DataLoader over a tiny dataset of the same shapes, read as
  lerobot-train reads it (x_dp3 only: the point-cloud column reads; x_act's images and x_rise's clouds
  read alike, see ``data_loading.txt``),
* ``encoder``: the observation encoder's forward (x_dp3: the PointNet; x_rise: the sparse ResNet14;
  x_act: the image backbone, once per camera),
* ``heads and the rest``: the rest of the forward (transformer, interaction, action and pose heads, loss),
* ``backward``, ``clip + AdamW``, ``EMA``.

Then the arithmetic: FLOPs of forward + backward counted by ``torch.utils.flop_counter`` (matmuls and
convolutions; the sparse encoder's gathers count nothing, its per-offset matmuls count), divided by their
time, against the machine's measured peak (a 2048 x 2048 float32 matmul at the same thread count). And
what was tried: the step at 1 and 2 torch threads; the EMA update with diffusers' ``foreach`` kernels
against its per-tensor loop (kept: ``ParameterEMA`` uses foreach); with ``--compile``, x_dp3's two UNets
(action and pose heads) under ``torch.compile`` against eager, compile time included.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_train_step.py             # ~2 min
    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_train_step.py --compile   # ~4 min
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_x_act  # noqa: E402
import bench_x_dp3  # noqa: E402
import bench_x_rise  # noqa: E402
from bench_common import command, interleaved_times, loadavg, machine, report  # noqa: E402
from bench_sparse_encoder import metaworld_clouds  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from lerobot_ximitator.core.ema import ParameterEMA  # noqa: E402

STAGES = ("data", "encoder", "heads and the rest", "backward", "clip + AdamW", "EMA")


def policies() -> dict[str, tuple[torch.nn.Module, dict, torch.nn.Module, float]]:
    """name -> (policy, batch, encoder module, grad clip norm)."""
    _, x_dp3 = bench_x_dp3.build_policies()
    clouds = metaworld_clouds(bench_x_rise.NUM_POINTS, 8)
    x_rise = bench_x_rise.build("cpu")["x_rise"]
    torch.manual_seed(0)
    x_act = bench_x_act.XACTPolicy(bench_x_act.configs(bench_x_act.SIZES)[1])
    return {
        "x_dp3": (x_dp3, bench_x_dp3.train_batch(x_dp3, bench_x_dp3.TRAIN_BATCH), x_dp3.encoder,
                  x_dp3.config.optimizer_grad_clip_norm),
        "x_rise": (x_rise, bench_x_rise.train_batch(x_rise, clouds, bench_x_rise.TRAIN_BATCH), x_rise.encoder, 0.0),
        "x_act": (x_act, bench_x_act.train_batch(x_act, bench_x_act.TRAIN_BATCH), x_act.model.backbone, 10.0),
    }  # fmt: skip


class StepTimer:
    """One training step of ``policy``, its stages timed (seconds, summed over the calls since ``clear``)."""

    def __init__(self, policy, batch: dict, encoder: torch.nn.Module, clip: float, loader=None) -> None:
        self.policy, self.batch, self.clip, self.loader = policy, batch, clip, loader
        self.spent: Counter = Counter()
        params = policy.get_optim_params() if hasattr(policy, "get_optim_params") else policy.parameters()
        self.optimizer = torch.optim.AdamW(params, lr=1e-4, weight_decay=1e-4)
        self._start = 0.0
        encoder.register_forward_pre_hook(self._enter)
        encoder.register_forward_hook(self._leave)
        policy.train()

    def _enter(self, *_) -> None:
        self._start = time.perf_counter()

    def _leave(self, *_) -> None:
        self.spent["encoder"] += time.perf_counter() - self._start

    def step(self) -> None:
        t = time.perf_counter()
        if self.loader is not None:
            next(
                self.loader
            )  # the batch read is timed; the step trains on the fixed batch of the right shapes
        t, t0 = time.perf_counter(), t
        self.spent["data"] += t - t0
        self.optimizer.zero_grad(set_to_none=True)
        encoder_before = self.spent["encoder"]
        loss, _ = self.policy.forward(self.batch)
        t, t0 = time.perf_counter(), t
        self.spent["heads and the rest"] += t - t0 - (self.spent["encoder"] - encoder_before)
        loss.backward()
        t, t0 = time.perf_counter(), t
        self.spent["backward"] += t - t0
        if self.clip > 0:
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.clip)
        self.optimizer.step()
        t, t0 = time.perf_counter(), t
        self.spent["clip + AdamW"] += t - t0
        if hasattr(self.policy, "update"):
            self.policy.update()
        self.spent["EMA"] += time.perf_counter() - t


def endless(loader):
    while True:
        yield from loader


def x_dp3_loader(policy, root: Path):
    """Batches of x_dp3's training windows over a tiny dataset of its shapes, as lerobot-train reads them."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.data import windows

    bench_x_dp3.make_tiny_dataset(root, num_episodes=8, episode_length=100, num_points=bench_x_dp3.NUM_POINTS)
    meta = LeRobotDataset("local/tiny", root=root).meta
    deltas = bench_x_dp3.lerobot_factory.resolve_delta_timestamps(policy.config, meta)
    ds = LeRobotDataset("local/tiny", root=root, delta_timestamps=deltas)
    if windows.fast_reads_enabled():
        windows.accelerate(ds)
    loader = torch.utils.data.DataLoader(ds, batch_size=bench_x_dp3.TRAIN_BATCH, shuffle=True, num_workers=0,
                                         generator=torch.Generator().manual_seed(0))  # fmt: skip
    return endless(loader)


def peak_gflops(repeats: int = 5) -> float:
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2 * 2048**3 / min(times) / 1e9


def flops_of_step(policy, batch: dict) -> int:
    policy.zero_grad(set_to_none=True)
    with FlopCounterMode(display=False) as counter:
        loss, _ = policy.forward(batch)
        loss.backward()
    policy.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def _ema_after_moving_weights(policy: torch.nn.Module, updates: int = 30) -> str:
    """The loop's and foreach's averages after ``updates`` EMA steps, the weights moved before each."""
    loop_module, fused_module = copy.deepcopy(policy), copy.deepcopy(policy)
    loop, fused = ParameterEMA(loop_module, 0.9999, 0.75), ParameterEMA(fused_module, 0.9999, 0.75)
    loop.ema.foreach, fused.ema.foreach = False, True
    g = torch.Generator().manual_seed(1)
    for _ in range(updates):
        with torch.no_grad():
            for p, q in zip(loop_module.parameters(), fused_module.parameters(), strict=True):
                step = torch.randn(p.shape, generator=g) * 1e-3
                p.add_(step)
                q.add_(step)
        loop.step()
        fused.step()
    pairs = list(zip(loop.ema.shadow_params, fused.ema.shadow_params, strict=True))
    equal = sum(torch.equal(p, q) for p, q in pairs)
    worst = max(float((p - q).abs().max()) for p, q in pairs)
    return f"{equal} of {len(pairs)} tensors bit-identical, largest difference {worst:.1e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compile", action="store_true", help="also x_dp3's UNets under torch.compile")
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/train_step.txt"))
    args = parser.parse_args()
    info, load_start, t_start = machine(), loadavg(), time.perf_counter()
    threads = torch.get_num_threads()
    built = policies()
    lines = [
        "Where a training step goes (benchmarks/bench_train_step.py)",
        f"command: {command()}",
        f"machine: {info}",
        f"timing:  ms per step, median of {args.repeats} steps after a warm-up, by stage (wall clock); torch at "
        f"{threads} threads; batch 64 x_dp3 (512 points), 32 x_rise (CPU preset, MetaWorld clouds), 32 x_act "
        "(two 128x128 cameras, the CPU-sized ACT)",
        "",
        "| policy | step (ms) | " + " | ".join(STAGES) + " |",
        "|---|---|" + "---|" * len(STAGES),
    ]
    arithmetic = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (policy, batch, encoder, clip) in built.items():
            loader = x_dp3_loader(policy, Path(tmp) / "ds") if name == "x_dp3" else None
            timer = StepTimer(policy, batch, encoder, clip, loader)
            timer.step()  # warm-up
            per_step = []
            stages = {s: [] for s in STAGES}
            for _ in range(args.repeats):
                timer.spent.clear()
                t = time.perf_counter()
                timer.step()
                per_step.append(time.perf_counter() - t)
                for s in STAGES:
                    stages[s].append(timer.spent[s])
            total = statistics.median(per_step)
            cells = []
            has_ema = bool(getattr(policy.config, "use_ema", False))
            for s in STAGES:
                v = statistics.median(stages[s])
                absent = (s == "data" and loader is None) or (s == "EMA" and not has_ema)
                cells.append("-" if absent else f"{v * 1e3:.0f} ({v / total:.0%})")
            lines.append(f"| {name} | {total * 1e3:.0f} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
            flops = flops_of_step(policy, batch)
            fb = statistics.median(stages["encoder"]) + statistics.median(stages["heads and the rest"])
            fb += statistics.median(stages["backward"])
            arithmetic.append((name, flops, fb))

            # the step at 1 and 2 threads, interleaved
            loader_free = StepTimer(policy, batch, torch.nn.Identity(), clip)

            def at(n: int, step=loader_free.step):
                def run() -> None:
                    torch.set_num_threads(n)
                    step()

                return run

            ts = interleaved_times({"1": at(1), "2": at(2)}, args.repeats)
            torch.set_num_threads(threads)
            one, two = statistics.median(ts["1"]), statistics.median(ts["2"])
            arithmetic[-1] += (one, two)

    peak = peak_gflops()
    lines += ["", f"arithmetic: forward + backward FLOPs (torch.utils.flop_counter) over their time; peak = a 2048 x 2048 "
              f"float32 matmul at {threads} threads: {peak:.0f} GFLOP/s",
              "", "| policy | GFLOP per step | GFLOP/s | of peak | step at 1 thread (ms) | at 2 threads (ms) | 2 / 1 |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, flops, fb, one, two in arithmetic:
        rate = flops / fb / 1e9
        lines.append(f"| {name} | {flops / 1e9:.1f} | {rate:.0f} | {rate / peak:.0%} | {one * 1e3:.0f} | "
                     f"{two * 1e3:.0f} | {two / one:.2f} |")  # fmt: skip

    # the EMA update: diffusers' per-tensor loop against its foreach kernels, on x_dp3's parameters
    x_dp3 = built["x_dp3"][0]
    loop, fused = ParameterEMA(x_dp3, 0.9999, 0.75), ParameterEMA(x_dp3, 0.9999, 0.75)
    loop.ema.foreach, fused.ema.foreach = False, True
    g = torch.Generator().manual_seed(0)
    for s_loop, s_fused in zip(loop.ema.shadow_params, fused.ema.shadow_params, strict=True):
        noise = torch.randn(s_loop.shape, generator=g) * 0.01  # averages away from the weights, alike
        s_loop.add_(noise)
        s_fused.add_(noise)
    ts = interleaved_times({"loop": loop.step, "foreach": fused.step}, 4 * args.repeats)
    # the weights held still, as above, the two can agree bit for bit; in training they move between
    # updates, and then they agree to float32 rounding only: check that case too
    weights_moved = _ema_after_moving_weights(x_dp3)
    a, b = statistics.median(ts["loop"]), statistics.median(ts["foreach"])
    same = all(
        torch.equal(p, q) for p, q in zip(loop.ema.shadow_params, fused.ema.shadow_params, strict=True)
    )
    n_params = sum(p.numel() for p in x_dp3.parameters())
    lines += ["", f"EMA update of x_dp3's {n_params / 1e6:.1f} M parameters ({len(loop.ema.shadow_params)} tensors): "
              f"per-tensor loop {a * 1e3:.1f} ms, foreach {b * 1e3:.1f} ms ({b / a:.2f}x); after "
              f"{4 * args.repeats} steps from the same (perturbed) averages they are {'bit-identical' if same else 'not bit-identical'}; "
              f"with the weights moved before each of 30 updates, as in training: {weights_moved}"]  # fmt: skip
    if args.compile:
        lines += ["", *compiled_heads(args.repeats)]
    lines += [
        "",
        f"wall time {time.perf_counter() - t_start:.0f} s; load average {load_start} -> {loadavg()}",
    ]
    report(lines, Path(args.out) if args.out else None)


def compiled_heads(repeats: int) -> list[str]:
    """x_dp3's action and pose UNets under torch.compile (inductor, CPU) against eager: a step without data/EMA."""
    _, eager = bench_x_dp3.build_policies()
    _, compiled = bench_x_dp3.build_policies()
    compiled.action_head.unet = torch.compile(compiled.action_head.unet)
    compiled.interaction.pose_head.unet = torch.compile(compiled.interaction.pose_head.unet)
    batch = bench_x_dp3.train_batch(eager, bench_x_dp3.TRAIN_BATCH)
    steps = {}
    for name, policy in (("eager", eager), ("compiled", compiled)):
        steps[name] = StepTimer(
            policy, batch, torch.nn.Identity(), policy.config.optimizer_grad_clip_norm
        ).step
    t = time.perf_counter()
    steps["compiled"]()  # compiles
    compile_s = time.perf_counter() - t
    steps["eager"]()
    ts = interleaved_times(steps, repeats)
    a, b = statistics.median(ts["eager"]), statistics.median(ts["compiled"])
    return [f"torch.compile of x_dp3's action and pose UNets: first step {compile_s:.0f} s (compiling), then "
            f"{b * 1e3:.0f} ms per step against {a * 1e3:.0f} ms eager ({b / a:.2f}x), batch {bench_x_dp3.TRAIN_BATCH}"]  # fmt: skip


if __name__ == "__main__":
    main()
