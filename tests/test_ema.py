"""EMA of the weights: evaluated and saved, and resumable (raw weights, EMA shadow and EMA step)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from common import make_policy, train_batch
from safetensors.torch import load_file

from lerobot_ximitator.core.ema import EMA_STATE_FILE, lerobot_train_is_resuming


def _train(policy, steps: int, seed: int = 0) -> None:
    opt = torch.optim.SGD(policy.parameters(), lr=0.5)
    policy.train()
    for i in range(steps):
        loss, _ = policy.forward(train_batch(policy, seed=seed + i))
        opt.zero_grad()
        loss.backward()
        opt.step()
        policy.update()


def _params(policy) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in policy.named_parameters()}


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
def test_checkpoint_holds_ema_weights_and_a_resumable_training_state(kind, tmp_path):
    torch.manual_seed(0)
    policy = make_policy(kind)
    _train(policy, 3)
    raw = _params(policy)
    policy.eval()
    ema = _params(policy)
    policy.train()
    ckpt = tmp_path / "checkpoints" / "000003" / "pretrained_model"
    policy.save_pretrained(ckpt)
    state = load_file(str(ckpt.parent / "training_state" / EMA_STATE_FILE))
    assert int(state["ema_step"]) == 3
    assert all(torch.equal(state[f"raw.{k}"], v) for k, v in raw.items())
    assert all(torch.equal(state[f"ema.{k}"], v) for k, v in ema.items())
    weights = load_file(str(ckpt / "model.safetensors"))
    assert all(torch.equal(weights[k], v) for k, v in ema.items())  # evaluation loads the EMA weights

    # resuming: train() holds the raw weights, eval() the EMA ones, and training continues exactly
    resumed = type(policy).from_pretrained(ckpt, resume_training=True)
    assert all(torch.equal(v, ema[k]) for k, v in resumed.named_parameters())  # loaded in eval mode
    resumed.train()
    assert all(torch.equal(v, raw[k]) for k, v in resumed.named_parameters())
    torch.manual_seed(1)
    _train(policy, 2, seed=10)
    torch.manual_seed(1)
    _train(resumed, 2, seed=10)
    assert resumed._ema.step_count == policy._ema.step_count == 5
    for a, b in ((policy, resumed), (policy.eval(), resumed.eval())):
        pa, pb = _params(a), _params(b)
        assert all(torch.allclose(pa[k], pb[k], atol=1e-6) for k in pa)

    # fine-tuning / evaluation: the EMA weights, no EMA state carried over
    fresh = type(policy).from_pretrained(ckpt, resume_training=False)
    assert fresh._ema is None
    assert all(torch.equal(v, ema[k]) for k, v in fresh.train().named_parameters())


def test_pre_gathered_state_dict_is_saved_as_ema_weights(tmp_path):
    """lerobot-train's FSDP path calls save_pretrained(state_dict=<gathered raw weights>)."""
    torch.manual_seed(0)
    policy = make_policy("x_dp3")
    _train(policy, 3)
    gathered = {k: v.detach().clone() for k, v in policy.state_dict().items()}  # raw, as FSDP gathers it
    policy.eval()
    ema = _params(policy)
    policy.train()
    ckpt = tmp_path / "000003" / "pretrained_model"
    policy.save_pretrained(ckpt, state_dict=gathered)
    weights = load_file(str(ckpt / "model.safetensors"))
    assert all(torch.equal(weights[k], v) for k, v in ema.items())
    state = load_file(str(ckpt.parent / "training_state" / EMA_STATE_FILE))
    assert all(torch.equal(state[f"raw.{k}"], gathered[k]) for k in ema)


def test_a_folder_outside_a_checkpoint_gets_no_training_state(tmp_path):
    policy = make_policy("dp3")
    _train(policy, 1)
    policy.save_pretrained(tmp_path / "my_model")
    assert not list(tmp_path.rglob(EMA_STATE_FILE))


def test_resume_is_read_from_lerobot_trains_command_line():
    assert lerobot_train_is_resuming(["--resume=true", "--config_path=x"])
    assert lerobot_train_is_resuming(["--resume", "True"])
    assert not lerobot_train_is_resuming(["--resume=false"])
    assert not lerobot_train_is_resuming(["--policy.path=x"])


# --- the real lerobot-train: 6 steps straight == 3 steps + --resume 3 steps -------------------------

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def _run(args: list[str]) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run([str(LEROBOT_TRAIN), *args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]


@pytest.mark.slow
def test_lerobot_train_resume_continues_the_ema_exactly(tmp_path):
    from test_train_e2e import tiny_train_args
    from tiny_dataset import make_tiny_dataset

    root = tmp_path / "ds"
    make_tiny_dataset(root, num_episodes=2, episode_length=20)
    extra = ["--policy.interaction.n_cond_steps=4", "--save_freq=3", "--seed=7"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    _run(tiny_train_args(root, straight, "x_dp3", steps=6)[1:] + extra)
    _run(tiny_train_args(root, split, "x_dp3", steps=3)[1:] + extra)
    ckpt3 = split / "checkpoints" / "000003" / "pretrained_model"
    assert (ckpt3.parent / "training_state" / EMA_STATE_FILE).is_file()
    _run(["--resume=true", f"--config_path={ckpt3 / 'train_config.json'}", "--steps=6"])

    a = straight / "checkpoints" / "000006"
    b = split / "checkpoints" / "000006"
    wa, wb = load_file(str(a / "pretrained_model" / "model.safetensors")), load_file(str(b / "pretrained_model" / "model.safetensors"))
    sa, sb = load_file(str(a / "training_state" / EMA_STATE_FILE)), load_file(str(b / "training_state" / EMA_STATE_FILE))
    assert int(sa["ema_step"]) == int(sb["ema_step"]) == 6
    for key in wa:
        assert torch.allclose(wa[key], wb[key], atol=1e-5), f"EMA weight {key} differs after resume"
    for key in (k for k in sa if k.startswith("raw.")):
        assert torch.allclose(sa[key], sb[key], atol=1e-5), f"raw weight {key} differs after resume"
