"""Cost of X-DP3 relative to DP3 at the same dimensions, measured in one process.

Builds ``dp3`` and ``x_dp3`` with default sizes (DP3 "simple" action head, default pose head,
512 points, state 9, action 4, one object pose 9) on the CPU and reports, as absolute numbers
and as the ratio x_dp3 / dp3:

1. parameters;
2. one training step at batch 64 (zero_grad + forward + backward + grad-clip + AdamW step);
3. one predicted chunk at batch 1 in eval mode (``predict_action_chunk``; for x_dp3 it includes
   the pose head), plus x_dp3's action path alone (F_vis + phi_a(P_prev) + action UNet), which is
   all an action needs: the pose head conditions on F_vis and the PAST actions, so it can run in
   parallel with, or after, the action is returned;
4. data loading per batch of 64 from an on-disk LeRobotDataset with each policy's delta
   timestamps (with lerobot_ximitator's per-feature window adapter), and for context x_dp3's
   cost without the adapter (every observation key over the 23-frame window);
5. time to action at a chunk boundary (observation in -> first action out, ``select_action`` at
   batch 1 with a full past; x_dp3 with its pose branch in the background, the default), and the
   steady-state steps per second of a real episode loop (``x_metaworld`` door-open-v3, 512 points,
   the env stepping between calls), x_dp3 vs dp3.

"chunk" (3) is the compute of both heads in sequence (``interaction.async_pose_branch=false``);
"time to action" (5) is what the robot waits for.

Timings use time.perf_counter, warm-up runs first, the policies' repetitions are interleaved
(A B, B A, ...) and the median (and the min) is reported.

    .venv/bin/python benchmarks/bench_x_dp3.py            # full run, writes benchmarks/results/x_dp3_vs_dp3.txt
    .venv/bin/python benchmarks/bench_x_dp3.py --quick    # smoke run (prints only)
"""

from __future__ import annotations

import argparse
import copy
import datetime
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import datasets
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # tiny_dataset.make_tiny_dataset

import lerobot.datasets.factory as lerobot_factory  # noqa: E402
from bench_common import (  # noqa: E402
    RatioTable,
    Timing,
    command,
    count,
    episode_loop,
    interleaved,
    loadavg,
    loader_pass,
    machine,
    prepare_eval,
    render_table,
    report,
    time_to_action,
)
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.envs.utils import preprocess_observation  # noqa: E402
from tiny_dataset import make_tiny_dataset  # noqa: E402

import lerobot_ximitator  # noqa: E402, F401  (installs the per-feature window adapter)
from lerobot_ximitator.data import windows  # noqa: E402
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig  # noqa: E402
from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD  # noqa: E402
from lerobot_ximitator.observation.config import ObservationConfig  # noqa: E402
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config  # noqa: E402
from lerobot_ximitator.policies.dp3.modeling_dp3 import DP3Policy  # noqa: E402
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config  # noqa: E402
from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy  # noqa: E402

NUM_POINTS, STATE_DIM, ACTION_DIM, POSE_DIM = 512, 9, 4, 9
TRAIN_BATCH, DATA_BATCH = 64, 64
SEED = 0
GOALS = {"params": 1.25, "train": 1.15, "chunk": 1.3, "data": 1.1, "time_to_action": 1.05, "loop_rate": 0.95}
LOOP_TASK = "door-open-v3"
HEADER = ("metric", "dp3 median", "x_dp3 median", "ratio", "ratio of mins", "goal", "result")
DEFAULT_OUT = REPO / "benchmarks" / "results" / "x_dp3_vs_dp3.txt"


# --------------------------------------------------------------------------------------------
# Policies and inputs
# --------------------------------------------------------------------------------------------


def build_policies() -> tuple[DP3Policy, XDP3Policy]:
    obs = {
        POINT_CLOUD: PolicyFeature(type=FeatureType.STATE, shape=(NUM_POINTS, 3)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
    }
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    pose = {OBJECT_POSE: PolicyFeature(type=FeatureType.STATE, shape=(POSE_DIM,))}
    torch.manual_seed(SEED)
    dp3 = DP3Policy(DP3Config(input_features=dict(obs), output_features=dict(out), device="cpu"))
    torch.manual_seed(SEED)
    xdp3 = XDP3Policy(XDP3Config(input_features={**obs, **pose}, output_features=dict(out), device="cpu"))
    return dp3, xdp3


def train_batch(policy: DP3Policy, batch_size: int) -> dict[str, torch.Tensor]:
    """A training batch with the shapes the data loader gives this policy (random values in [-1, 1])."""
    g = torch.Generator().manual_seed(SEED)
    cfg = policy.config
    w = len(cfg.action_delta_indices)  # 16 for dp3, 23 for x_dp3 (N past + H target)

    def rand(*shape):
        return torch.rand(*shape, generator=g) * 2 - 1

    batch = {
        POINT_CLOUD: rand(batch_size, cfg.n_obs_steps, NUM_POINTS, 3),
        "observation.state": rand(batch_size, cfg.n_obs_steps, STATE_DIM),
        "action": rand(batch_size, w, ACTION_DIM),
        "action_is_pad": torch.zeros(batch_size, w, dtype=torch.bool),
    }
    if isinstance(policy, XDP3Policy):
        batch[OBJECT_POSE] = rand(batch_size, w, POSE_DIM)
        batch[f"{OBJECT_POSE}_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    return batch


def make_train_step(policy: DP3Policy) -> Callable[[], None]:
    policy.train()
    cfg = policy.config
    optimizer = cfg.get_optimizer_preset().build(policy.parameters())  # AdamW, as lerobot-train
    batch = train_batch(policy, TRAIN_BATCH)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.optimizer_grad_clip_norm)
        optimizer.step()

    return step


def eval_obs() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(SEED + 1)
    return {
        POINT_CLOUD: torch.rand(1, 2, NUM_POINTS, 3, generator=g) * 2 - 1,
        "observation.state": torch.rand(1, 2, STATE_DIM, generator=g) * 2 - 1,
    }


def env_frame() -> dict[str, torch.Tensor]:
    """One observation frame as the env gives it (B = 1): what ``select_action`` takes."""
    return {k: v[:, -1] for k, v in eval_obs().items()}


def loop_env() -> XMetaWorldEnvConfig:
    return XMetaWorldEnvConfig(
        task=LOOP_TASK,
        episode_length=1000,
        terminate_on_success=False,
        obs=ObservationConfig(num_points=NUM_POINTS),
    )


def loop_batch(obs: dict) -> dict[str, torch.Tensor]:
    batch = preprocess_observation(obs)
    return {k: batch[k] for k in (POINT_CLOUD, "observation.state")}


def xdp3_action_only(policy: XDP3Policy, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """What an action needs: A_t = UNet_a(F_vis + phi_a(P_prev)); no pose head, no phi_p."""
    inter = policy.interaction
    with torch.no_grad():
        f_vis = policy.encode(obs)
        _, past_poses, has_past = inter.past(f_vis)
        return policy.executed(policy.action_head.sample(inter.action_condition(f_vis, past_poses, has_past)))


def xdp3_pose_only(policy: XDP3Policy, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """The pose branch alone: P_t = UNet_p(F_vis + phi_p(A_prev)) (F_vis recomputed)."""
    inter = policy.interaction
    with torch.no_grad():
        f_vis = policy.encode(obs)
        past_actions, _, has_past = inter.past(f_vis)
        return inter.pose_head.sample(inter.pose_condition(f_vis, past_actions, has_past))


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def data_loading(root: Path, cfgs: dict[str, DP3Config], num_batches: int, repeats: int) -> tuple[dict, dict]:
    meta = LeRobotDataset("local/tiny", root=root).meta
    deltas = {name: lerobot_factory.resolve_delta_timestamps(cfg, meta) for name, cfg in cfgs.items()}
    # Context: x_dp3 without the adapter would need EVERY observation key over its 23-frame window.
    window = [i / meta.fps for i in cfgs["x_dp3"].window.indices]
    deltas["x_dp3_no_adapter"] = {
        k: window for k in meta.features if k.startswith("observation.") or k == "action"
    }
    datasets = {
        name: LeRobotDataset("local/tiny", root=root, delta_timestamps=dt) for name, dt in deltas.items()
    }
    if windows.fast_reads_enabled():  # what lerobot-train's make_dataset gives both dp3 and x_dp3
        for ds in datasets.values():
            windows.accelerate(ds)
    num_batches = min(num_batches, len(datasets["dp3"]) // DATA_BATCH)
    med = interleaved(
        {n: loader_pass(ds, DATA_BATCH, num_batches, SEED) for n, ds in datasets.items()}, repeats, warmup=1
    )
    windows_used = {n: {k: len(v) for k, v in dt.items()} for n, dt in deltas.items()}
    reader = type(getattr(datasets["dp3"], "reader", None)).__name__  # LeRobot's DatasetReader or ours
    return {n: t * (1 / num_batches) for n, t in med.items()}, {
        "windows": windows_used,
        "num_batches": num_batches,
        "reader": reader,
    }


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: few repeats, small dataset, no file written"
    )
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count(), help="torch.set_num_threads (default: all cores)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"results file (default: {DEFAULT_OUT.relative_to(REPO)}; none with --quick)",
    )
    args = parser.parse_args()
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    q = args.quick
    reps = {"train": (3, 1) if q else (15, 3), "chunk": (5, 2) if q else (30, 5), "data": 2 if q else 7,
            "action": 5 if q else 30, "loop": (2, 24) if q else (6, 104)}  # fmt: skip
    episodes, ep_len, data_batches = (3, 50, 2) if q else (10, 100, 8)

    torch.set_num_threads(args.threads)
    datasets.disable_progress_bars()
    torch.manual_seed(SEED)
    started = time.perf_counter()
    load_start = loadavg()
    dp3, xdp3 = build_policies()

    table = RatioTable()
    row = table.add

    # 1. parameters
    p_dp3, p_x = count(dp3), count(xdp3)
    row("parameters", p_dp3, p_x, "{:,}", GOALS["params"])
    inter = xdp3.interaction
    breakdown = (
        f"x_dp3 parameters: encoder {count(xdp3.encoder):,}, action head {count(xdp3.action_head):,}, "
        f"phi_a {count(inter.cond.phi_a):,}, phi_p {count(inter.cond.phi_p):,}, pose head {count(inter.pose_head):,}"
    )

    # 2. training step
    print("timing training steps ...", flush=True)
    t = interleaved({"dp3": make_train_step(dp3), "x_dp3": make_train_step(xdp3)}, *reps["train"])
    row(f"train step, batch {TRAIN_BATCH} (ms)", t["dp3"] * 1e3, t["x_dp3"] * 1e3, "{:.1f}", GOALS["train"])

    # 3. one predicted chunk at batch 1
    print("timing chunk prediction ...", flush=True)
    obs = eval_obs()
    for p in (dp3, xdp3):
        prepare_eval(p)
    xdp3.config.interaction.async_pose_branch = False  # the compute of both heads, in sequence
    xdp3_10 = copy.deepcopy(
        xdp3
    )  # same weights and history; the pose head at 10 DDIM steps (the old default)
    xdp3_10.interaction.pose_head.num_inference_steps = 10
    t = interleaved(
        {
            "dp3": lambda: dp3.predict_action_chunk(obs),
            "x_dp3": lambda: xdp3.predict_action_chunk(obs),
            "x_dp3_10": lambda: xdp3_10.predict_action_chunk(obs),
            "x_dp3_action": lambda: xdp3_action_only(xdp3, obs),
            "x_dp3_pose": lambda: xdp3_pose_only(xdp3, obs),
        },
        *reps["chunk"],
    )
    row("chunk, batch 1, action+pose (ms)", t["dp3"] * 1e3, t["x_dp3"] * 1e3, "{:.2f}", GOALS["chunk"])
    row("chunk, batch 1, action path only (ms)", t["dp3"] * 1e3, t["x_dp3_action"] * 1e3, "{:.2f}")
    row("  pose head at 10 DDIM steps (ms)", t["dp3"] * 1e3, t["x_dp3_10"] * 1e3, "{:.2f}")
    row("  x_dp3 pose branch alone (ms)", t["dp3"] * 1e3, t["x_dp3_pose"] * 1e3, "{:.2f}")
    xdp3.config.interaction.async_pose_branch = True

    # 5. time to action, and the episode loop with a real env
    print("timing time to action and the episode loop ...", flush=True)
    inline = copy.deepcopy(xdp3)
    inline.config.interaction.async_pose_branch = False
    ms = {n: [x * 1e3 for x in v] for n, v in time_to_action(
        {"dp3": dp3, "x_dp3": xdp3, "x_dp3_inline": inline}, env_frame(), reps["action"]).items()}  # fmt: skip
    tta = {n: Timing(statistics.median(v), min(v)) for n, v in ms.items()}
    row("time to action, batch 1 (ms)", tta["dp3"], tta["x_dp3"], "{:.2f}", GOALS["time_to_action"])
    row("  x_dp3 with async_pose_branch=false (ms)", tta["dp3"], tta["x_dp3_inline"], "{:.2f}")
    xdp3_10.config.interaction.async_pose_branch = True
    loop = episode_loop({"dp3": dp3, "x_dp3": xdp3, "x_dp3_inline": inline, "x_dp3_10": xdp3_10}, loop_env(), loop_batch,
                        episodes=reps["loop"][0], steps=reps["loop"][1], seed=SEED)  # fmt: skip
    rate = {n: v["steps_per_s"] for n, v in loop.items()}
    row(
        f"episode loop, {LOOP_TASK} (steps/s)",
        rate["dp3"],
        rate["x_dp3"],
        "{:.1f}",
        GOALS["loop_rate"],
        at_least=True,
    )
    row("  x_dp3 with async_pose_branch=false (steps/s)", rate["dp3"], rate["x_dp3_inline"], "{:.1f}")
    row("  x_dp3, pose head at 10 DDIM steps (steps/s)", rate["dp3"], rate["x_dp3_10"], "{:.1f}")
    row(
        "  loop: select_action at a boundary (ms)",
        loop["dp3"]["boundary_ms"],
        loop["x_dp3"]["boundary_ms"],
        "{:.1f}",
    )
    row("  loop: any other step (ms)", loop["dp3"]["other_ms"], loop["x_dp3"]["other_ms"], "{:.1f}")

    # 4. data loading
    print("building the dataset and timing data loading ...", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        make_tiny_dataset(
            root, num_episodes=episodes, episode_length=ep_len, num_points=NUM_POINTS, seed=SEED
        )
        per_batch, info = data_loading(
            root, {"dp3": dp3.config, "x_dp3": xdp3.config}, data_batches, reps["data"]
        )
    row(
        f"data, batch {DATA_BATCH} (ms/batch)",
        per_batch["dp3"] * 1e3,
        per_batch["x_dp3"] * 1e3,
        "{:.1f}",
        GOALS["data"],
    )
    row(
        "  x_dp3 WITHOUT adapter (ms/batch)",
        per_batch["dp3"] * 1e3,
        per_batch["x_dp3_no_adapter"] * 1e3,
        "{:.1f}",
    )

    lines = [
        "X-DP3 vs DP3 (same dimensions, one process, cpu)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"sizes:   {NUM_POINTS} points, state {STATE_DIM}, action {ACTION_DIM}, pose {POSE_DIM}; horizon {dp3.config.horizon}, "
        f"n_obs_steps {dp3.config.n_obs_steps}, N {xdp3.config.interaction.n_cond_steps}; action head down_dims "
        f"{tuple(dp3.config.action_head.down_dims)}, pose head down_dims {tuple(inter.pose_head.config.down_dims)}, "
        f"{dp3.config.action_head.num_inference_steps} DDIM steps ({dp3.config.action_head.timestep_spacing} spacing) for "
        f"the action head, {inter.pose_head.num_inference_steps} ({inter.pose_head.config.timestep_spacing}) for the pose head",
        f"loop:    {reps['loop'][0]} episodes x {reps['loop'][1]} steps per policy (rate from step K on), time to action "
        f"{reps['action']} boundaries (+2 warm-up)",
        f"repeats: train {reps['train'][0]} (+{reps['train'][1]} warm-up), chunk {reps['chunk'][0]} (+{reps['chunk'][1]}), "
        f"data {reps['data']} passes of {info['num_batches']} batches (+1) over {episodes}x{ep_len} frames; medians, interleaved",
        "",
    ]
    lines += render_table(HEADER, table.rows)
    lines += [
        "",
        breakdown,
        "ratio = x_dp3 / dp3 of the medians (the verdict); ratio of mins = of the fastest repeats (least disturbed by "
        "other processes).",
        "action path only = encode + phi_a + action UNet (what an action waits for); the pose branch conditions on "
        "F_vis and the past ACTIONS, so it is off the action's critical path.",
        "chunk = predict_action_chunk with both heads in sequence (the compute); time to action = select_action at "
        "a chunk boundary with the pose branch in the background (the default), its pose branch collected after "
        "the timer; episode loop = x_metaworld stepping between select_action calls, driven by the same random-walk actions for every policy.",
        f"frames loaded per sample: {info['windows']}",
        f"dataset reader: {info['reader']} (LEROBOT_XIMITATOR_FAST_READS={os.environ.get('LEROBOT_XIMITATOR_FAST_READS', 'unset')})",
        f"adapter installed: {windows.is_installed()}; wall time {time.perf_counter() - started:.0f} s; "
        f"load average at start {load_start}, at end {loadavg()} (other processes share the cores: see README)",
    ]
    report(lines, out)


if __name__ == "__main__":
    main()
