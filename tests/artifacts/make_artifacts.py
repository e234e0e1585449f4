"""Make the saved-by-an-earlier-version artifacts that ``tests/test_saved_artifacts.py`` loads.

Users keep checkpoints and datasets across upgrades (and on the Hub), so renaming a module, a
sidecar file or a state-dict key must not break them. This script was run ONCE, at the commit named
in ``tests/artifacts/PROVENANCE.md``, and its outputs are committed; running it again on newer code
would defeat the purpose (the test would compare new code with itself). It uses only the command
lines and LeRobot's loading API, which stay stable:

1. ``lerobot-ximitator-record``: a 2-episode reach-v3 recording (64 points, one 32x32 video camera)
   with its observation-settings sidecar, kept as ``tests/artifacts/dataset/reach``.
2. ``lerobot-train``, 2 steps, tiny sizes: one checkpoint per policy type (x_dp3 also in the
   uni_aux and mba_cascade modes), kept as ``tests/artifacts/checkpoints/<name>`` (config, weights,
   processors; x_act without its randomly initialised ResNet-18 weights, which would be 45 MB: the
   test rebuilds them from the seed saved here).
3. For every checkpoint, loaded with ``from_pretrained`` and its saved processors: the actions (and
   X- policies' ``current_pose``) of ``select_action`` over 3 chunks on fixed observations with a
   fixed seed, and the training losses of ``forward`` on a fixed batch: ``expected.safetensors``.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python tests/artifacts/make_artifacts.py --out=tests/artifacts
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

BIN = Path(sys.executable).parent
# Small enough to commit (about 3 MB in all): 2-stage UNets of 16 / 32 channels, kernel 3.
HEAD = ["--policy.action_head.down_dims=[16,32]", "--policy.action_head.diffusion_step_embed_dim=16",
        "--policy.action_head.kernel_size=3", "--policy.action_head.n_groups=4",
        "--policy.action_head.num_inference_steps=3"]  # fmt: skip
POSE = ["--policy.interaction.pose_head.down_dims=[16,32]", "--policy.interaction.pose_head.diffusion_step_embed_dim=16",
        "--policy.interaction.pose_head.kernel_size=3", "--policy.interaction.pose_head.n_groups=4",
        "--policy.interaction.projector_hidden_dim=16", "--policy.interaction.n_cond_steps=4"]  # fmt: skip
RISE = ["--policy.encoder_widths=[8,16]", "--policy.dim_model=32", "--policy.n_heads=4", "--policy.n_encoder_layers=1",
        "--policy.dim_feedforward=64", "--policy.voxel_size=0.02"]  # fmt: skip
ACT = ["--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=4",
       "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1",
       "--policy.latent_dim=8", "--policy.chunk_size=16", "--policy.n_action_steps=4"]  # fmt: skip
CHECKPOINTS: dict[str, tuple[str, list[str]]] = {
    "dp3": ("dp3", HEAD),
    "x_dp3": ("x_dp3", HEAD + POSE),
    "x_dp3_uni_aux": ("x_dp3", HEAD + POSE + ["--policy.interaction.mode=uni_aux"]),
    "x_dp3_mba_cascade": ("x_dp3", HEAD + POSE + ["--policy.interaction.mode=mba_cascade"]),
    "rise": ("rise", HEAD + RISE),
    "x_rise": ("x_rise", HEAD + RISE + POSE),
    "x_act": ("x_act", ACT + POSE),
}
BACKBONE_PREFIX = "model.backbone."
"""x_act's ResNet-18 weights: left out of the committed file (random init, re-made from BACKBONE_SEED)."""
BACKBONE_SEED = 1234
STEPS = 12
"""select_action calls per checkpoint: 3 chunks of K = 4 (x_act) or more than one chunk of K = 8."""


def run(args: list[str]) -> None:
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{args[0]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def observations(policy, dataset_root: Path, n: int):
    """``n`` consecutive raw frames of episode 0 (batch of 1), as an env would give them."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/reach", root=dataset_root)
    keys = list(policy.config.input_features)
    out = []
    for i in range(n):
        item = ds[i]
        out.append({k: item[k].unsqueeze(0) for k in keys})
    return out


def training_batch(policy, seed: int):
    """A fixed, already normalised training batch of 3 rows over the policy's windows; row 0 has no past."""
    import torch

    g = torch.Generator().manual_seed(seed)
    cfg = policy.config
    b = 3
    batch = {}
    obs_steps = len(cfg.observation_delta_indices) if cfg.observation_delta_indices else None
    for key, feature in cfg.input_features.items():
        shape = tuple(feature.shape)
        batch[key] = torch.rand(b, *((obs_steps,) if obs_steps else ()), *shape, generator=g)
    w = len(cfg.action_delta_indices)
    batch["action"] = torch.rand(b, w, cfg.output_features["action"].shape[0], generator=g) * 2 - 1
    batch["action_is_pad"] = torch.zeros(b, w, dtype=torch.bool)
    batch["action_is_pad"][0, 0] = True  # a sample at the episode start: no past
    if getattr(cfg, "pose_feature", None) is not None:
        batch["observation.object_pose"] = torch.rand(b, w, cfg.pose_dim, generator=g) * 2 - 1
        batch["observation.object_pose_is_pad"] = batch["action_is_pad"].clone()
    return batch


def expected_outputs(ckpt: Path, dataset_root: Path, trained_with: dict | None = None) -> dict:
    """Actions, poses and a training loss of ``ckpt``; ``trained_with``: interaction settings to put back
    (options added after the checkpoint was saved, whose current default differs from the rule it
    was trained with)."""
    import torch
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_ximitator  # noqa: F401  (registers the types)

    policy_type = json.loads((ckpt / "config.json").read_text())["type"]
    policy = get_policy_class(policy_type).from_pretrained(ckpt)
    for key, value in (trained_with or {}).items():
        setattr(policy.config.interaction, key, value)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    out = {}
    torch.manual_seed(0)
    policy.reset()
    actions, poses = [], []
    for obs in observations(policy, dataset_root, STEPS):
        with torch.no_grad():
            action = post(policy.select_action(pre(obs)))
        actions.append(action)
        if hasattr(policy, "current_pose"):
            poses.append(policy.current_pose)
    out["actions"] = torch.cat(actions)
    if poses:
        out["current_pose"] = torch.cat(poses)
    policy.train()
    batch = training_batch(policy, seed=1)
    torch.manual_seed(2)
    loss, info = policy.forward(batch)
    out["loss"] = loss.detach().reshape(1)
    for key in ("loss_action", "loss_pose"):
        if key in (info or {}):
            out[key] = torch.tensor([float(info[key])])
    return {k: v.contiguous().float() for k, v in out.items()}


def seeded_backbone() -> dict:
    """x_act's backbone weights as ``tests/test_saved_artifacts.py`` rebuilds them: LeRobot's ACT keeps
    ``torchvision.models.resnet18`` up to ``layer4`` (no ``fc``; frozen batch norms, so no
    ``num_batches_tracked``), here made after ``torch.manual_seed(BACKBONE_SEED)``."""
    import torch
    import torchvision

    torch.manual_seed(BACKBONE_SEED)
    fresh = torchvision.models.resnet18(weights=None).state_dict()
    return {BACKBONE_PREFIX + k: v.clone() for k, v in fresh.items()
            if not k.startswith("fc.") and not k.endswith("num_batches_tracked")}  # fmt: skip


def strip_backbone(ckpt: Path) -> None:
    from safetensors.torch import load_file, save_file

    path = ckpt / "model.safetensors"
    state = load_file(path)
    save_file({k: v for k, v in state.items() if not k.startswith(BACKBONE_PREFIX)}, path)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("tests/artifacts"))
    args = parser.parse_args()
    out: Path = args.out
    dataset_root = out / "dataset" / "reach"
    if dataset_root.exists():
        shutil.rmtree(dataset_root)
    run([str(BIN / "lerobot-ximitator-record"), "--task=reach-v3", "--num_episodes=2", "--seed=0",
         "--dataset.repo_id=local/reach", f"--dataset.root={dataset_root}", "--dataset.image_mode=video",
         "--progress=false", "--obs.num_points=64", "--obs.image_height=32", "--obs.image_width=32",
         "--obs.cameras=[corner2]"])  # fmt: skip
    from safetensors.torch import save_file

    for name, (policy_type, extra) in CHECKPOINTS.items():
        print(f"training {name}", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            run([str(BIN / "lerobot-train"), f"--policy.type={policy_type}", "--dataset.repo_id=local/reach",
                 f"--dataset.root={dataset_root}", f"--output_dir={tmp}/train", "--steps=2", "--batch_size=2",
                 "--save_freq=2", "--num_workers=0", "--seed=7", "--policy.device=cpu", "--policy.push_to_hub=false",
                 "--wandb.enable=false", *extra])  # fmt: skip
            src = Path(tmp) / "train" / "checkpoints" / "last" / "pretrained_model"
            dst = out / "checkpoints" / name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)
        if policy_type == "x_act":
            # Replace the backbone by one the test can rebuild (seeded init), then compute the outputs.
            from safetensors.torch import load_file

            state = load_file(dst / "model.safetensors")
            backbone = seeded_backbone()
            assert set(backbone) == {k for k in state if k.startswith(BACKBONE_PREFIX)}
            state.update(backbone)
            save_file(state, dst / "model.safetensors")
        save_file(expected_outputs(dst, dataset_root), dst / "expected.safetensors")
        if policy_type == "x_act":
            strip_backbone(dst)
        for junk in ("train_config.json",):
            (dst / junk).unlink(missing_ok=True)  # absolute tmp paths; not needed to load
    print("done")


if __name__ == "__main__":
    main()
