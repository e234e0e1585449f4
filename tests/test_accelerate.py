"""More than one process: ``accelerate launch --cpu --num_processes=2 lerobot-train`` (gloo, LeRobot's
multi-GPU path on the CPU) for every policy type, with a probe on each rank (tests/ddp_probe.py):
the ranks train on disjoint samples that respect the data windows, hold identical weights, the EMA
is stepped once per optimiser step and is identical on both ranks, and the checkpoint (written by
the main process) holds those EMA weights."""

from __future__ import annotations

import json
import os
import socket
import subprocess
from pathlib import Path

import pytest
import torch
from commands import BIN, TINY_ACT, TINY_RISE
from safetensors.torch import load_file

PROBE = Path(__file__).with_name("ddp_probe.py")
STEPS = 4
TINY_DIFFUSION = ["--policy.action_head.down_dims=[32,64]", "--policy.action_head.num_inference_steps=2"]
POLICIES = {
    "dp3": TINY_DIFFUSION,
    "x_dp3": TINY_DIFFUSION + ["--policy.interaction.n_cond_steps=4"],
    "rise": TINY_RISE,
    "x_rise": TINY_RISE + ["--policy.interaction.n_cond_steps=4"],
    "x_act": TINY_ACT,
}


def free_port() -> int:
    """A port nobody listens on now: the suite's workers run these tests side by side, and two
    rendezvous on accelerate's default port 29500 would collide."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("policy_type", sorted(POLICIES))
def test_two_processes_train_as_one(policy_type, reach_cameras, tmp_path):
    reach = reach_cameras
    out, probe = tmp_path / "train", tmp_path / "probe"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    cmd = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1",
           "--mixed_precision=no", "--dynamo_backend=no", f"--main_process_port={free_port()}",
           str(PROBE), str(probe),
           f"--policy.type={policy_type}", "--dataset.repo_id=local/reach", f"--dataset.root={reach}",
           f"--output_dir={out}", f"--steps={STEPS}", "--batch_size=2", f"--save_freq={STEPS}", "--log_freq=1",
           "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
           *POLICIES[policy_type]]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"accelerate launch failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    ranks = [json.loads((probe / f"rank{r}.json").read_text()) for r in (0, 1)]
    weights = [load_file(str(probe / f"rank{r}.safetensors")) for r in (0, 1)]
    assert [r["num_processes"] for r in ranks] == [2, 2] and [r["steps"] for r in ranks] == [STEPS, STEPS]

    # distributed sampling: each rank its own samples, every one a valid training window
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    first, second = set(ranks[0]["indices"]), set(ranks[1]["indices"])
    assert len(ranks[0]["indices"]) == len(ranks[1]["indices"]) == 2 * STEPS and not first & second
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    episodes = LeRobotDatasetMetadata("local/reach", root=reach).episodes
    ends = [int(e) for e in episodes["dataset_to_index"]]
    drop = config.get("drop_n_last_frames") or 0
    dropped = {i for end in ends for i in range(end - drop, end)}
    assert (first | second) and not (first | second) & dropped, (
        f"samples from the last {drop} frames of an episode"
    )

    # identical weights on both ranks (DDP), the EMA stepped once per optimiser step and identical too
    raw = {k: v for k, v in weights[0].items() if k.startswith("raw.")}
    assert raw and all(torch.equal(v, weights[1][k]) for k, v in raw.items())
    saved = load_file(str(ckpt / "model.safetensors"))
    if config.get("use_ema"):
        assert [r["ema_steps"] for r in ranks] == [STEPS, STEPS]
        ema = {k[len("ema.") :]: v for k, v in weights[0].items() if k.startswith("ema.")}
        assert all(torch.equal(v, weights[1][f"ema.{k}"]) for k, v in ema.items())
        assert any(not torch.equal(v, weights[0][f"raw.{k}"]) for k, v in ema.items())  # not the raw weights
        expected = ema
    else:
        assert [r["ema_steps"] for r in ranks] == [None, None]
        expected = {k[len("raw.") :]: v for k, v in raw.items()}
    # the checkpoint (the main process's) holds exactly those weights
    assert set(expected) <= set(saved), sorted(set(expected) - set(saved))[:5]
    assert all(torch.equal(saved[k], v) for k, v in expected.items())
