"""Cost of X-ACT relative to LeRobot's ACT at the same dimensions, measured in one process.

Builds LeRobot's ``act`` and our ``x_act`` at the CPU preset (d_model 256, FFN 1024, 2 encoder and
2 VAE-encoder layers, ResNet18 without pretrained weights), two cameras at 128x128, state 9, action
4, one object pose 9, H = 48, K = 8, N = 8, and reports, as absolute numbers and as the ratio
x_act / act:

1. parameters (also at LeRobot's default ACT sizes, d_model 512, FFN 3200, 4 + 4 layers);
2. one training step at batch 32 (zero_grad + forward + backward + grad-clip 10 + AdamW step);
3. one predicted chunk at batch 1 in eval mode: act's ``predict_action_chunk`` vs x_act's with a
   full past (condition tokens, action chunk and pose chunk), plus x_act's action path alone (what an
   action waits for: the pose head conditions on F_vis and the PAST actions);
4. data loading per batch of 32 from an on-disk two-camera VIDEO dataset (synthetic frames), each
   policy's dataset made by lerobot-train's ``make_dataset``: act (LeRobot's reader), x_act (fast
   column reads), x_act with ``cache_decoded_frames``; and x_act's data time as a fraction of its
   training step;
5. time to action at a chunk boundary (observation in -> first action out, ``select_action`` at
   batch 1 with a full past; x_act with its pose branch in the background, the default), and the
   steady-state steps per second of a real episode loop (``x_metaworld`` door-open-v3, cameras
   corner2 + gripperPOV at 128x128, the env stepping between calls), x_act vs act.

"chunk" (3) is the compute of both heads in sequence (``interaction.async_pose_branch=false``);
"time to action" (5) is what the robot waits for.

Timings use time.perf_counter, warm-up runs first, the repetitions are interleaved (A B, B A, ...)
and the median (and the min) is reported.

    .venv/bin/python benchmarks/bench_x_act.py            # full run, writes benchmarks/results/x_act_vs_act.txt
    .venv/bin/python benchmarks/bench_x_act.py --quick    # smoke run (prints only)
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
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import lerobot.datasets.factory as lerobot_factory  # noqa: E402
from bench_common import (  # noqa: E402
    RatioTable,
    command,
    count,
    episode_loop,
    interleaved_times,
    loadavg,
    loader_pass,
    machine,
    render_table,
    report,
    time_to_action,
    verdict,
)
from lerobot.configs.default import DatasetConfig  # noqa: E402
from lerobot.configs.train import TrainPipelineConfig  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.envs.utils import preprocess_observation  # noqa: E402
from lerobot.policies.act.configuration_act import ACTConfig  # noqa: E402
from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: E402

import lerobot_ximitator  # noqa: E402, F401  (installs the data adapters)
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig  # noqa: E402
from lerobot_ximitator.features import OBJECT_POSE  # noqa: E402
from lerobot_ximitator.observation.config import ObservationConfig  # noqa: E402
from lerobot_ximitator.policies.x_act.configuration_x_act import CPU_PRESET, XACTConfig  # noqa: E402
from lerobot_ximitator.policies.x_act.modeling_x_act import XACTPolicy  # noqa: E402

CAMERAS = ("observation.images.corner2", "observation.images.gripperPOV")
IMAGE, STATE_DIM, ACTION_DIM, POSE_DIM = 128, 9, 4, 9
TRAIN_BATCH = DATA_BATCH = 32
EPISODES, EPISODE_LENGTH, FPS = 10, 100, 80
SEED = 0
GOALS = {"params": 1.25, "train": 1.2, "chunk": 1.3, "data": 1.1, "data_share": 0.2, "time_to_action": 1.05,
         "loop_rate": 0.95}  # fmt: skip
LOOP_TASK = "door-open-v3"
DEFAULT_OUT = REPO / "benchmarks" / "results" / "x_act_vs_act.txt"
SIZES = {**CPU_PRESET, "chunk_size": 48, "n_action_steps": 8, "pretrained_backbone_weights": None}


def features(with_pose: bool) -> dict[str, PolicyFeature]:
    f = {cam: PolicyFeature(type=FeatureType.VISUAL, shape=(3, IMAGE, IMAGE)) for cam in CAMERAS}
    f["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,))
    if with_pose:
        f[OBJECT_POSE] = PolicyFeature(type=FeatureType.STATE, shape=(POSE_DIM,))
    return f


def configs(sizes: dict) -> tuple[ACTConfig, XACTConfig]:
    out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    common = dict(output_features=out, device="cpu", **sizes)
    return ACTConfig(input_features=features(False), **common), XACTConfig(
        input_features=features(True), **common
    )


def train_batch(policy, batch_size: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(SEED)
    w = len(policy.config.action_delta_indices)
    b = {cam: torch.rand(batch_size, 3, IMAGE, IMAGE, generator=g) for cam in CAMERAS}
    b["observation.state"] = torch.randn(batch_size, STATE_DIM, generator=g)
    b["action"] = torch.randn(batch_size, w, ACTION_DIM, generator=g)
    b["action_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    if isinstance(policy, XACTPolicy):
        b[OBJECT_POSE] = torch.rand(batch_size, w, POSE_DIM, generator=g) * 2 - 1
        b[f"{OBJECT_POSE}_is_pad"] = torch.zeros(batch_size, w, dtype=torch.bool)
    return b


def make_train_step(policy) -> Callable[[], None]:
    batch = train_batch(policy, TRAIN_BATCH)
    policy.train()
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4, weight_decay=1e-4)

    def step() -> None:
        opt.zero_grad()
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        opt.step()

    return step


def eval_obs() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(SEED + 1)
    obs = {cam: torch.rand(1, 3, IMAGE, IMAGE, generator=g) for cam in CAMERAS}
    obs["observation.state"] = torch.randn(1, STATE_DIM, generator=g)
    return obs


def loop_env() -> XMetaWorldEnvConfig:
    cameras = [c.removeprefix("observation.images.") for c in CAMERAS]
    obs = ObservationConfig(cameras=cameras, image_height=IMAGE, image_width=IMAGE)
    return XMetaWorldEnvConfig(task=LOOP_TASK, episode_length=1000, terminate_on_success=False, obs=obs)


def loop_batch(obs: dict) -> dict[str, torch.Tensor]:
    batch = preprocess_observation(obs)
    return {k: batch[k] for k in (*CAMERAS, "observation.state")}


def with_full_past(policy: XACTPolicy, obs: dict) -> None:
    """Fill x_act's history so that every timed chunk runs the condition tokens (the costly case; the
    history is rolling, so it stays full)."""
    policy.eval().reset()
    while not bool(policy.interaction.past(obs["observation.state"])[2].all()):
        policy.predict_action_chunk(obs)


def x_act_action_only(policy: XACTPolicy, obs: dict) -> torch.Tensor:
    """What an action waits for: F_vis, F_pose = phi_a(P_prev) and ACT's transformer; no pose head, no phi_p."""
    with torch.no_grad():
        past_actions, past_poses, has_past = policy.interaction.past(obs["observation.state"])
        vis = policy.model.visual_tokens(policy._images(obs))
        f_pose = policy.interaction.action_condition(vis, past_poses, has_past)
        return policy.model.predict_actions(obs["observation.state"], None, vis, f_pose, has_past)[0]


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------


def make_video_dataset(root: Path) -> None:
    """10 x 100 frames, two 128x128 video cameras (panning blocky texture + a moving square), state,
    action and an object pose moving along a smooth path (rotation about z). Synthetic frames."""
    rng = np.random.default_rng(SEED)
    feats = {
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": None},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
        OBJECT_POSE: {"dtype": "float32", "shape": (POSE_DIM,), "names": None},
    }
    for cam in CAMERAS:
        feats[cam] = {"dtype": "video", "shape": (IMAGE, IMAGE, 3), "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create(
        repo_id="local/x_act_bench", fps=FPS, features=feats, root=root, use_videos=True
    )
    textures = {
        cam: np.kron(
            rng.integers(0, 256, (IMAGE // 8, (IMAGE + EPISODE_LENGTH) // 8 + 1, 3)), np.ones((8, 8, 1))
        )
        for cam in CAMERAS
    }
    for episode in range(EPISODES):
        for t in range(EPISODE_LENGTH):
            angle = 0.02 * t + episode
            pose = [0.1 * np.cos(angle), 0.1 * np.sin(angle), 0.02, np.cos(angle), np.sin(angle), 0, -np.sin(angle),
                    np.cos(angle), 0]  # fmt: skip
            frame = {
                "observation.state": rng.normal(0, 1, STATE_DIM).astype(np.float32),
                "action": rng.normal(0, 1, ACTION_DIM).astype(np.float32),
                OBJECT_POSE: np.asarray(pose, dtype=np.float32),
                "task": "synthetic",
            }
            for c, cam in enumerate(CAMERAS):
                img = textures[cam][:, t : t + IMAGE].copy()
                y = (3 * t + 40 * c + 13 * episode) % (IMAGE - 16)
                img[y : y + 16, y : y + 16] = 255
                frame[cam] = img.astype(np.uint8)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()


def make_dataset(root: Path, policy_cfg) -> LeRobotDataset:
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id="local/x_act_bench", root=str(root)), policy=policy_cfg
    )
    return lerobot_factory.make_dataset(cfg)


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def timed(fns: dict[str, Callable[[], object]], repeats: int, warmup: int) -> dict[str, tuple[float, float]]:
    """(median, min) seconds per call of each fn, interleaved."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    return {n: (statistics.median(ts), min(ts)) for n, ts in interleaved_times(fns, repeats).items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: few repeats, no file written")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="torch.set_num_threads")
    parser.add_argument(
        "--out", type=Path, default=None, help="results file (default: benchmarks/results/...)"
    )
    args = parser.parse_args()
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    q = args.quick
    reps = {"train": (2, 1) if q else (6, 1), "chunk": (3, 1) if q else (15, 3), "data": 2 if q else 5,
            "action": 4 if q else 40, "loop": (2, 24) if q else (6, 104)}  # fmt: skip
    data_batches = 1 if q else 3

    torch.set_num_threads(args.threads)
    datasets.disable_progress_bars()
    torch.manual_seed(SEED)
    started, load_start = time.perf_counter(), loadavg()
    act_cfg, x_cfg = configs(SIZES)
    act, xact = ACTPolicy(act_cfg), XACTPolicy(x_cfg)

    table = RatioTable()
    row = table.add

    # 1. parameters
    row("parameters (CPU preset)", count(act), count(xact), "{:,}", GOALS["params"])
    inter = xact.interaction
    breakdown = (
        f"x_act parameters (CPU preset): ACT network {count(xact.model):,} (of which backbone "
        f"{count(xact.model.backbone):,}), phi_a {count(inter.cond.phi_a):,}, phi_p {count(inter.cond.phi_p):,}, "
        f"pose head {count(inter.pose_head):,}"
    )
    big_act, big_x = configs({"chunk_size": 48, "n_action_steps": 8, "pretrained_backbone_weights": None})
    row("parameters (LeRobot's ACT sizes)", count(ACTPolicy(big_act)), count(XACTPolicy(big_x)), "{:,}")
    wide_ffn = configs(SIZES)[1]
    wide_ffn.interaction.condition_dim_feedforward = wide_ffn.dim_feedforward
    row("  condition tokens with ACT's FFN width", count(act), count(XACTPolicy(wide_ffn)), "{:,}")

    # 2. training step
    print("timing training steps ...", flush=True)
    t = timed({"act": make_train_step(act), "x_act": make_train_step(xact)}, *reps["train"])
    train_ms = {k: (v[0] * 1e3, v[1] * 1e3) for k, v in t.items()}
    row(f"train step, batch {TRAIN_BATCH} (ms)", train_ms["act"], train_ms["x_act"], "{:.0f}", GOALS["train"])

    # 3. one chunk at batch 1
    print("timing chunk prediction ...", flush=True)
    obs = eval_obs()
    act.eval()
    xact.config.interaction.async_pose_branch = False  # the compute of both heads, in sequence
    with_full_past(xact, obs)
    xact10 = copy.deepcopy(xact)  # same weights and full history; x_dp3's 10 pose-head DDIM steps
    xact10.interaction.pose_head.num_inference_steps = 10

    t = timed(
        {"act": lambda: act.predict_action_chunk(obs), "x_act": lambda: xact.predict_action_chunk(obs),
         "x_act_10": lambda: xact10.predict_action_chunk(obs),
         "x_act_action": lambda: x_act_action_only(xact, obs)},
        *reps["chunk"],
    )  # fmt: skip
    ms = {k: (v[0] * 1e3, v[1] * 1e3) for k, v in t.items()}
    row("chunk, batch 1, action+pose (ms)", ms["act"], ms["x_act"], "{:.1f}", GOALS["chunk"])
    row("chunk, batch 1, action path only (ms)", ms["act"], ms["x_act_action"], "{:.1f}")
    row("  pose head at 10 DDIM steps (ms)", ms["act"], ms["x_act_10"], "{:.1f}")
    xact.config.interaction.async_pose_branch = True

    # 5. time to action, and the episode loop with a real env
    print("timing time to action and the episode loop ...", flush=True)
    inline = copy.deepcopy(xact)
    inline.config.interaction.async_pose_branch = False
    policies = {"act": act, "x_act": xact, "x_act_inline": inline}
    t = {n: [x * 1e3 for x in v] for n, v in time_to_action(policies, obs, reps["action"]).items()}
    tta = {n: (statistics.median(v), min(v)) for n, v in t.items()}
    row("time to action, batch 1 (ms)", tta["act"], tta["x_act"], "{:.1f}", GOALS["time_to_action"])
    row("  x_act with async_pose_branch=false (ms)", tta["act"], tta["x_act_inline"], "{:.1f}")
    loop = episode_loop(
        policies, loop_env(), loop_batch, episodes=reps["loop"][0], steps=reps["loop"][1], seed=SEED
    )
    rate = {n: v["steps_per_s"] for n, v in loop.items()}
    row(
        f"episode loop, {LOOP_TASK} (steps/s)",
        rate["act"],
        rate["x_act"],
        "{:.1f}",
        GOALS["loop_rate"],
        at_least=True,
    )
    row("  x_act with async_pose_branch=false (steps/s)", rate["act"], rate["x_act_inline"], "{:.1f}")
    row(
        "  loop: select_action at a boundary (ms)",
        loop["act"]["boundary_ms"],
        loop["x_act"]["boundary_ms"],
        "{:.1f}",
    )
    row("  loop: any other step (ms)", loop["act"]["other_ms"], loop["x_act"]["other_ms"], "{:.1f}")

    # 4. data loading
    print("building the video dataset and timing data loading ...", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "video"
        t0 = time.perf_counter()
        make_video_dataset(root)
        make_s = time.perf_counter() - t0
        x_cached_cfg = configs(SIZES)[1]
        x_cached_cfg.cache_decoded_frames = True
        views = {
            "act": make_dataset(root, configs(SIZES)[0]),
            "x_act": make_dataset(root, configs(SIZES)[1]),
            "x_act_cached": make_dataset(root, x_cached_cfg),
        }
        readers = {n: type(ds.reader).__name__ for n, ds in views.items()}
        windows = {n: {k: len(v) for k, v in (ds.delta_timestamps or {}).items()} for n, ds in views.items()}
        loads = {n: loader_pass(ds, DATA_BATCH, data_batches, SEED) for n, ds in views.items()}
        t = timed(loads, reps["data"], warmup=1)
    data_ms = {k: (v[0] * 1e3 / data_batches, v[1] * 1e3 / data_batches) for k, v in t.items()}
    row(f"data, batch {DATA_BATCH} (ms/batch)", data_ms["act"], data_ms["x_act"], "{:.0f}", GOALS["data"])
    row("  x_act with cache_decoded_frames (ms/batch)", data_ms["act"], data_ms["x_act_cached"], "{:.0f}")
    share = data_ms["x_act"][0] / train_ms["x_act"][0]
    share_cached = data_ms["x_act_cached"][0] / train_ms["x_act"][0]

    header = ("metric", "act median", "x_act median", "ratio", "ratio of mins", "goal", "result")
    lines = [
        "X-ACT vs LeRobot's ACT (same dimensions, one process, cpu)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"sizes:   CPU preset {CPU_PRESET}, resnet18 (no pretrained weights), 2 cameras {IMAGE}x{IMAGE}, state "
        f"{STATE_DIM}, action {ACTION_DIM}, pose {POSE_DIM}; H {x_cfg.chunk_size}, K {x_cfg.n_action_steps}, "
        f"N {x_cfg.interaction.n_cond_steps}; pose head down_dims {tuple(inter.pose_head.config.down_dims)}, "
        f"{inter.pose_head.num_inference_steps} DDIM step(s), {inter.pose_head.config.timestep_spacing} spacing",
        f"repeats: train {reps['train'][0]} (+{reps['train'][1]} warm-up), chunk {reps['chunk'][0]} "
        f"(+{reps['chunk'][1]}), data {reps['data']} passes of {data_batches} batches (+1) over "
        f"{EPISODES}x{EPISODE_LENGTH} frames; medians, interleaved",
        f"loop:    {reps['loop'][0]} episodes x {reps['loop'][1]} steps per policy (rate from step K on), time to action "
        f"{reps['action']} boundaries (+2 warm-up)",
        "",
    ]
    lines += render_table(header, table.rows)
    lines += [
        "",
        f"x_act data time / x_act train step: {share:.3f} without the frame cache, {share_cached:.3f} with it "
        f"(goal < {GOALS['data_share']}: {verdict(share, GOALS['data_share'])} / {verdict(share_cached, GOALS['data_share'])})",
        breakdown,
        "ratio = x_act / act of the medians (the verdict); ratio of mins = of the fastest repeats.",
        "chunk: act = its predict_action_chunk (backbone, encoder, decoder over H = 48); x_act = with a full past "
        "(condition tokens both ways, ACT with F_pose, pose head), both heads in sequence (the compute). action path "
        "only = what an action waits for. time to action = select_action at a chunk boundary with the pose branch in "
        "the background (the default), its pose branch collected after the timer; episode loop = x_metaworld "
        "stepping between select_action calls, driven by the same random-walk actions for every policy.",
        f"data: SYNTHETIC frames (dataset written in {make_s:.0f} s, LeRobot's default video encoder); readers "
        f"{readers}; frames per sample {windows}",
        f"wall time {time.perf_counter() - started:.0f} s; load average at start {load_start}, at end {loadavg()} "
        "(other processes share the cores: trust the ratios more than the absolute times)",
    ]
    report(lines, out)


if __name__ == "__main__":
    main()
