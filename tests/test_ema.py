"""EMA of the weights: evaluated and saved, and resumable (raw weights, EMA shadow and EMA step)."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest
import torch
from commands import run_command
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
    proc = run_command([str(LEROBOT_TRAIN), *args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]


def _continued(ema3: dict, raw4: dict, step3: int) -> dict:
    """The EMA one step after ``ema3`` (at EMA step ``step3``), given the raw weights ``raw4``, by diffusers'
    EMAModel with DP3's schedule: what a resume that restored the EMA exactly must give."""
    from diffusers.training_utils import EMAModel

    names = sorted(ema3)
    params = [torch.nn.Parameter(raw4[n].clone()) for n in names]
    ema = EMAModel(params, decay=0.9999, use_ema_warmup=True, inv_gamma=1.0, power=0.75)
    ema.shadow_params = [ema3[n].clone() for n in names]
    ema.optimization_step = step3
    ema.step(params)
    return dict(zip(names, ema.shadow_params, strict=True))


@pytest.mark.slow
def test_lerobot_train_resume_continues_the_ema_exactly(tmp_path):
    """3 steps, then ``--resume`` to 6 at a learning rate that moves the weights (lr 1e-3, constant):
    the first resumed step's EMA is exactly the saved EMA advanced by one step with the resumed raw
    weights, and the EMA step count runs on; a resume whose EMA state file is gone fails that check.

    Not compared: the weights against an uninterrupted 6-step run. LeRobot 0.6.1 restores the torch RNG
    and then creates the DataLoader iterator, which draws its base seed from that RNG, so the diffusion
    noise after a resume is not the uninterrupted run's (seen: bit-identical states at step 3, the
    torch RNG state and weights differ from step 4 on, by about one step's update)."""
    from commands import tiny_train_args
    from tiny_dataset import make_tiny_dataset

    root = tmp_path / "ds"
    make_tiny_dataset(root, num_episodes=2, episode_length=20)
    extra = ["--policy.interaction.n_cond_steps=4", "--save_freq=3", "--seed=7", "--policy.optimizer_lr=1e-3",
             "--policy.scheduler_warmup_steps=0", "--policy.scheduler_name=constant"]  # fmt: skip
    split = tmp_path / "split"
    _run(tiny_train_args(root, split, "x_dp3", steps=3)[1:] + extra)
    ckpt3 = split / "checkpoints" / "000003"
    assert (ckpt3 / "training_state" / EMA_STATE_FILE).is_file()
    bare = tmp_path / "bare"  # the same checkpoint without our EMA state (a negative control)
    shutil.copytree(ckpt3, bare / "checkpoints" / "000003")
    (bare / "checkpoints" / "000003" / "training_state" / EMA_STATE_FILE).unlink()
    bare_config = bare / "checkpoints" / "000003" / "pretrained_model" / "train_config.json"
    bare_config.write_text(json.dumps({**json.loads(bare_config.read_text()), "output_dir": str(bare)}))
    _run(["--resume=true", f"--config_path={ckpt3 / 'pretrained_model' / 'train_config.json'}", "--steps=6",
          "--save_freq=1"])  # fmt: skip
    _run(["--resume=true", f"--config_path={bare_config}", "--steps=4", "--save_freq=1"])

    def state(run: Path, step: str) -> tuple[dict, dict, int]:
        s = load_file(str(run / "checkpoints" / step / "training_state" / EMA_STATE_FILE))
        raw = {k[4:]: v for k, v in s.items() if k.startswith("raw.")}
        return raw, {k[4:]: v for k, v in s.items() if k.startswith("ema.")}, int(s["ema_step"])

    raw3, ema3, step3 = state(split, "000003")
    raw4, ema4, step4 = state(split, "000004")
    assert (step3, step4, state(split, "000006")[2]) == (3, 4, 6)
    moved = max((raw4[k] - raw3[k]).abs().max().item() for k in raw3)
    assert moved > 1e-4, f"the resumed step moved no raw weight by more than {moved}: the test could not fail"
    expected = _continued(ema3, raw4, step3)
    for key in ema4:
        assert torch.allclose(ema4[key], expected[key], rtol=0, atol=1e-7), (
            f"EMA {key} did not continue exactly"
        )
    # the EMA in model.safetensors is that EMA
    saved = load_file(str(split / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors"))
    assert set(saved) == set(ema4) and all(torch.equal(saved[k], ema4[k]) for k in ema4)

    raw_b, ema_b, step_b = state(bare, "000004")  # a fresh EMA: the check above must fail on it
    assert step_b == 1
    expected_b = _continued(ema3, raw_b, step3)
    assert max((ema_b[k] - expected_b[k]).abs().max().item() for k in ema_b) > 1e-4
