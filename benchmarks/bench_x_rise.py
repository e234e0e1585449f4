"""Cost of X-RISE relative to RISE at the same sizes, both presets, measured in one process.

Builds ``rise`` and ``x_rise`` (lightweight pose head, the default) and ``x_rise`` with the
paper-sized pose head (``pose_head_like_action_head=true``, the authors' code) at the paper's sizes
and at ``--policy.preset=cpu``, on MetaWorld point clouds (512 points, xyz, 5 mm voxels; action 4,
one object pose 9), and reports, as absolute numbers and as the ratio x_rise / rise:

1. parameters (paper: 71 M / 51 M = 1.39x with the paper-sized head);
2. one training step at batch 32 (zero_grad + forward + backward + AdamW step), on a batch of
   real MetaWorld clouds;
3. one predicted chunk at batch 1 in eval mode, both heads in sequence
   (``interaction.async_pose_branch=false``; paper: 1.83x);
4. time to action at a chunk boundary (``select_action`` at batch 1 with a full past, the pose
   branch in the background, the default), cpu preset;
5. the sparse encoder on those clouds: milliseconds per cloud (eval, batch 1 and batch 8) and the
   voxels / tokens per cloud.

Timings use time.perf_counter, warm-up runs first, the policies' repetitions are interleaved and
the median (and the min) is reported.

    .venv/bin/python benchmarks/bench_x_rise.py           # full run, writes benchmarks/results/x_rise_vs_rise.txt
    .venv/bin/python benchmarks/bench_x_rise.py --quick   # smoke run (prints only)
"""

from __future__ import annotations

import argparse
import copy
import datetime
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_common import (  # noqa: E402
    RatioTable,
    Timing,
    command,
    count,
    interleaved,
    loadavg,
    machine,
    prepare_eval,
    render_table,
    report,
    time_to_action,
)
from bench_sparse_encoder import TASKS, metaworld_clouds  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402

from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD  # noqa: E402
from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig  # noqa: E402
from lerobot_ximitator.policies.rise.modeling_rise import RISEPolicy  # noqa: E402
from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig  # noqa: E402
from lerobot_ximitator.policies.x_rise.modeling_x_rise import XRISEPolicy  # noqa: E402

NUM_POINTS, ACTION_DIM, POSE_DIM = 512, 4, 9
TRAIN_BATCH = 32
SEED = 0
GOALS = {"params": 1.25, "train": 1.15, "chunk": 1.3, "time_to_action": 1.05}
HEADER = ("metric", "rise median", "x_rise median", "ratio", "ratio of mins", "goal", "result")
DEFAULT_OUT = REPO / "benchmarks" / "results" / "x_rise_vs_rise.txt"


def build(preset: str | None) -> dict[str, RISEPolicy]:
    """rise, x_rise (lightweight pose head) and x_rise_paper_head at one preset, same seed."""
    obs = {
        POINT_CLOUD: PolicyFeature(type=FeatureType.STATE, shape=(NUM_POINTS, 3)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(9,)),
    }
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    pose = {OBJECT_POSE: PolicyFeature(type=FeatureType.STATE, shape=(POSE_DIM,))}
    common = dict(output_features=out, device="cpu", preset=preset)
    policies = {}
    torch.manual_seed(SEED)
    policies["rise"] = RISEPolicy(RISEConfig(input_features=dict(obs), **common))
    torch.manual_seed(SEED)
    policies["x_rise"] = XRISEPolicy(XRISEConfig(input_features={**obs, **pose}, **common))
    torch.manual_seed(SEED)
    policies["x_rise_paper_head"] = XRISEPolicy(
        XRISEConfig(input_features={**obs, **pose}, pose_head_like_action_head=True, **common)
    )
    return policies


def train_batch(policy: RISEPolicy, clouds: torch.Tensor, batch_size: int) -> dict[str, torch.Tensor]:
    """A training batch with the shapes the data loader gives this policy: real clouds, random targets."""
    g = torch.Generator().manual_seed(SEED)
    w = len(policy.config.action_delta_indices)  # 16 for rise, 24 for x_rise (N past + H target)
    reps = -(-batch_size // len(clouds))
    batch = {
        POINT_CLOUD: clouds.repeat(reps, 1, 1)[:batch_size, None],
        "action": torch.rand(batch_size, w, ACTION_DIM, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(batch_size, w, dtype=torch.bool),
    }
    if isinstance(policy, XRISEPolicy):
        batch[OBJECT_POSE] = torch.rand(batch_size, w, POSE_DIM, generator=g) * 2 - 1
        batch[f"{OBJECT_POSE}_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    return batch


def make_train_step(policy: RISEPolicy, clouds: torch.Tensor) -> Callable[[], None]:
    policy.train()
    optimizer = policy.config.get_optimizer_preset().build(policy.parameters())  # AdamW, as lerobot-train
    batch = train_batch(policy, clouds, TRAIN_BATCH)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        loss, _ = policy.forward(batch)
        loss.backward()  # RISE trains without gradient clipping (grad_clip_norm 0)
        optimizer.step()

    return step


def ms(t: Timing) -> Timing:
    return t * 1e3


def bench_preset(preset: str | None, clouds: torch.Tensor, reps: dict, table: RatioTable) -> list[str]:
    label = preset or "paper"
    policies = build(preset)
    rise, x_rise, paper = policies["rise"], policies["x_rise"], policies["x_rise_paper_head"]
    row = table.add

    row(f"[{label}] parameters", count(rise), count(x_rise), "{:,}", GOALS["params"])
    row(f"[{label}]   x_rise, paper-sized pose head", count(rise), count(paper), "{:,}")

    print(f"[{label}] timing training steps ...", flush=True)
    t = interleaved({n: make_train_step(p, clouds) for n, p in policies.items()}, *reps["train"])
    row(
        f"[{label}] train step, batch {TRAIN_BATCH} (ms)",
        ms(t["rise"]),
        ms(t["x_rise"]),
        "{:.0f}",
        GOALS["train"],
    )
    row(
        f"[{label}]   x_rise, paper-sized pose head (ms)", ms(t["rise"]), ms(t["x_rise_paper_head"]), "{:.0f}"
    )

    print(f"[{label}] timing chunk prediction ...", flush=True)
    obs = {POINT_CLOUD: clouds[:1, None]}
    for p in policies.values():
        prepare_eval(p)
        if isinstance(p, XRISEPolicy):
            p.config.interaction.async_pose_branch = False  # the compute of both heads, in sequence
    t = interleaved(
        {n: (lambda p=p: p.predict_action_chunk(obs)) for n, p in policies.items()}, *reps["chunk"]
    )
    row(
        f"[{label}] chunk, batch 1, action+pose (ms)",
        ms(t["rise"]),
        ms(t["x_rise"]),
        "{:.1f}",
        GOALS["chunk"],
    )
    row(
        f"[{label}]   x_rise, paper-sized pose head (ms)", ms(t["rise"]), ms(t["x_rise_paper_head"]), "{:.1f}"
    )

    if preset == "cpu":
        print(f"[{label}] timing time to action ...", flush=True)
        for p in (x_rise, paper):
            p.config.interaction.async_pose_branch = True
        inline = copy.deepcopy(x_rise)
        inline.config.interaction.async_pose_branch = False
        frame = {POINT_CLOUD: clouds[:1]}
        tta = time_to_action({"rise": rise, "x_rise": x_rise, "x_rise_inline": inline}, frame, reps["action"])
        tta = {n: Timing(statistics.median(v), min(v)) for n, v in tta.items()}
        row(
            f"[{label}] time to action, batch 1 (ms)",
            ms(tta["rise"]),
            ms(tta["x_rise"]),
            "{:.1f}",
            GOALS["time_to_action"],
        )
        row(
            f"[{label}]   x_rise with async_pose_branch=false (ms)",
            ms(tta["rise"]),
            ms(tta["x_rise_inline"]),
            "{:.1f}",
        )

    inter = x_rise.interaction
    return [
        f"[{label}] rise parameters: encoder {count(rise.encoder):,}, transformer {count(rise.transformer):,}, "
        f"action head {count(rise.action_head):,}; x_rise adds phi_a {count(inter.cond.phi_a):,}, phi_p "
        f"{count(inter.cond.phi_p):,}, pose head {count(inter.pose_head):,} (paper-sized: "
        f"{count(paper.interaction.pose_head):,}); encoder widths {tuple(rise.config.encoder_widths)}, d "
        f"{rise.config.dim_model}, FFN {rise.config.dim_feedforward}, {rise.config.n_encoder_layers}+"
        f"{rise.config.n_decoder_layers} layers, action UNet {tuple(rise.config.action_head.down_dims)} "
        f"({rise.config.action_head.num_inference_steps} DDIM steps), pose head {tuple(inter.pose_head.config.down_dims)} "
        f"({inter.pose_head.num_inference_steps} step)"
    ]


def encoder_rows(clouds: torch.Tensor, reps: int) -> list[str]:
    """The sparse encoder (eval, no grad) per cloud, and voxels / tokens per cloud, both presets."""
    lines = ["", "sparse encoder on the MetaWorld clouds (eval, no grad; ms per cloud, median (min)):"]
    for preset in (None, "cpu"):
        policy = RISEPolicy(
            RISEConfig(
                input_features={POINT_CLOUD: PolicyFeature(type=FeatureType.STATE, shape=(NUM_POINTS, 3))},
                output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))},
                device="cpu",
                preset=preset,
            )
        ).eval()
        enc = policy.encoder
        with torch.no_grad():
            one = interleaved(
                {"b1": lambda e=enc: e.encode(clouds[:1]), "b8": lambda e=enc: e.encode(clouds)}, reps, 1
            )
            out = enc.encode(clouds)
        sites = {s: v.float().mean().item() for s, v in out.sites_per_stride.items()}
        lines.append(
            f"  {preset or 'paper'}: batch 1 {one['b1'].median * 1e3:.1f} ({one['b1'].min * 1e3:.1f}) ms, batch 8 "
            f"{one['b8'].median * 1e3 / len(clouds):.1f} ({one['b8'].min * 1e3 / len(clouds):.1f}) ms per cloud; mean "
            "voxels per cloud by stride "
            + ", ".join(f"{s}: {v:.0f}" for s, v in sorted(sites.items()))
            + f"; tokens per cloud {out.num_tokens.tolist()} (dropped {int(out.num_dropped.sum())})"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: few repeats, no file written")
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count(), help="torch.set_num_threads (default: all cores)"
    )
    parser.add_argument("--presets", default="cpu,paper", help="comma-separated: cpu, paper")
    parser.add_argument(
        "--out", type=Path, default=None, help=f"results file (default: {DEFAULT_OUT.relative_to(REPO)})"
    )
    args = parser.parse_args()
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    q = args.quick
    reps = {
        "cpu": {
            "train": (2, 1) if q else (10, 2),
            "chunk": (3, 1) if q else (20, 3),
            "action": 3 if q else 20,
        },
        "paper": {
            "train": (1, 1) if q else (5, 1),
            "chunk": (2, 1) if q else (10, 2),
            "action": 3 if q else 10,
        },
    }

    torch.set_num_threads(args.threads)
    started, load_start = time.perf_counter(), loadavg()
    print("rendering MetaWorld clouds ...", flush=True)
    clouds = metaworld_clouds(NUM_POINTS, 8)
    table = RatioTable()
    notes = []
    for name in args.presets.split(","):
        notes += bench_preset(None if name == "paper" else name, clouds, reps[name], table)
    notes += encoder_rows(clouds, 3 if q else 10)

    lines = [
        "X-RISE vs RISE (same sizes, one process, cpu)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"clouds:  MetaWorld renders ({', '.join(TASKS)}; default observation preset, seed 0), {NUM_POINTS} points, "
        f"xyz, 5 mm voxels; action {ACTION_DIM}, pose {POSE_DIM}, H 16, K 8, N 8",
        f"repeats: {reps}; medians, interleaved",
        "",
        *render_table(HEADER, table.rows),
        "",
        *notes,
        "",
        "ratio = x_rise / rise of the medians (the verdict); ratio of mins = of the fastest repeats. Rows without a "
        "goal are context: the paper-sized pose head is the authors' (a copy of the action head: UNet, 20 DDIM steps).",
        "chunk = predict_action_chunk with both heads in sequence (the compute); time to action = select_action at a "
        "chunk boundary with the pose branch in the background (the default), collected after the timer.",
        f"wall time {time.perf_counter() - started:.0f} s; load average at start {load_start}, at end {loadavg()}",
    ]
    report(lines, out)


if __name__ == "__main__":
    main()
