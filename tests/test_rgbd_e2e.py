"""RGB-D end to end: record depth as LeRobot does -> lerobot-ximitator-depth-to-cloud -> stock lerobot-train
x_dp3 -> stock lerobot-eval in an env that gives depth images, plus what the 12-bit depth video costs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from commands import run_command

from lerobot_ximitator.features import CALIBRATION_FILE, DATASET_SIDECAR, POINT_CLOUD

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
TASK = "door-open-v3"
OBS = ["--obs.depth=true", "--obs.image_height=64", "--obs.image_width=64", "--obs.num_points=128"]


def run(args: list[str], ok: bool = True) -> subprocess.CompletedProcess:
    proc = run_command(args, env=ENV, capture_output=True, text=True, timeout=900)
    if ok:
        assert proc.returncode == 0, f"{args[0]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory) -> dict[str, Path]:
    """One door-open-v3 demo recorded as RGB-D (64x64 colour + depth video, calibration) and its cloud copy."""
    tmp = tmp_path_factory.mktemp("rgbd")
    run([str(BIN / "lerobot-ximitator-record"), f"--task={TASK}", "--num_episodes=1", "--seed=0",
         "--dataset.repo_id=local/rgbd", f"--dataset.root={tmp / 'rgbd'}", "--progress=false", *OBS])  # fmt: skip
    run([str(BIN / "lerobot-ximitator-depth-to-cloud"), "--repo_id=local/rgbd", f"--root={tmp / 'rgbd'}",
         "--output.repo_id=local/cloud", f"--output.root={tmp / 'cloud'}", "--progress=false"])  # fmt: skip
    return {"rgbd": tmp / "rgbd", "cloud": tmp / "cloud", "tmp": tmp}


def test_the_recording_is_a_standard_rgbd_dataset(rgbd):
    info = json.loads((rgbd["rgbd"] / "meta" / "info.json").read_text())["features"]
    depth = info["observation.images.corner2_depth"]
    assert depth["dtype"] == "video" and depth["shape"] == [64, 64, 1] and depth["info"]["is_depth_map"]
    assert depth["info"]["video.pix_fmt"] == "gray12le" and info["observation.images.corner2"]["shape"] == [
        64,
        64,
        3,
    ]
    assert POINT_CLOUD not in info
    calibration = json.loads((rgbd["rgbd"] / CALIBRATION_FILE).read_text())["cameras"]["corner2"]
    assert (
        calibration["width"] == 64
        and calibration["color"] == "corner2"
        and calibration["depth_unit_m"] == 0.001
    )
    cloud_info = json.loads((rgbd["cloud"] / "meta" / "info.json").read_text())["features"]
    assert (
        cloud_info[POINT_CLOUD]["shape"] == [128 * 3] and "observation.images.corner2_depth" not in cloud_info
    )
    sidecar = json.loads((rgbd["cloud"] / DATASET_SIDECAR).read_text())
    assert sidecar["depth_cloud"]["calibration"]["cameras"]["corner2"] == calibration
    assert sidecar["depth_cloud"]["settings"]["num_points"] == 128 and sidecar["obs"]["depth"] is True


def _first_frame_raw_depth(root: Path) -> np.ndarray:
    """The env's own uint16 depth of episode 0's first frame (the env reset with the recorded seed)."""
    from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv
    from lerobot_ximitator.observation.config import ObservationConfig

    sidecar = json.loads((root / DATASET_SIDECAR).read_text())
    env = XMetaWorldEnv(TASK, obs=ObservationConfig.from_dict(sidecar["obs"]))
    try:
        obs, _ = env.reset(seed=sidecar["episodes"][0]["seed"])
    finally:
        env.close()
    return obs["corner2_depth"][..., 0]


def quantisation_bound_mm(z_mm: np.ndarray) -> np.ndarray:
    """Half a step of LeRobot's 12-bit log depth code at ``z`` (``configs/video.py``: 0.01-10 m, shift 3.5 m)
    plus the half millimetre of rounding its decoder does to give whole millimetres."""
    lo, hi, shift = 10.0, 10000.0, 3500.0
    step = (z_mm + shift) * (np.log(hi + shift) - np.log(lo + shift)) / 4095
    return step / 2 + 0.5


def test_decoded_depth_and_its_cloud_stay_within_the_12_bit_quantisation(rgbd):
    """LeRobot decodes the 12-bit log depth video to millimetres; against the env's raw depth of the same
    frame every valid pixel is within half a quantisation step (0.66 / 0.74 / 0.82 mm at 0.5 / 1 / 1.5 m)
    plus the rounding to whole millimetres, so every cloud point is within that times its ray's length."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.observation.depth import CloudSettings, DepthCloudMaker, load_calibration

    raw = _first_frame_raw_depth(rgbd["rgbd"]).astype(np.float64)
    decoded = LeRobotDataset("local/rgbd", root=rgbd["rgbd"])[0]["observation.images.corner2_depth"].numpy()[
        0
    ]
    valid = (raw >= 100) & (raw <= 10000)
    assert valid.mean() > 0.5
    err = np.abs(decoded - raw)[valid]
    bound = quantisation_bound_mm(raw[valid])
    assert (err <= bound + 1e-6).all(), f"max error {err.max()} mm"
    assert err.max() <= 1.4 and err.max() > 0  # quantised, and by no more than that

    calib = load_calibration(rgbd["rgbd"] / CALIBRATION_FILE)
    maker = DepthCloudMaker(
        calib, CloudSettings(depth_min=0.1, depth_max=10.0, crop_min=[-9] * 3, crop_max=[9] * 3)
    )
    a, b = maker.camera_points("corner2", raw), maker.camera_points("corner2", decoded)
    assert a.shape == b.shape  # every valid pixel stays valid
    rays = calib["corner2"].intrinsics.rays()
    worst = (quantisation_bound_mm(raw.reshape(-1)) / 1000 * np.linalg.norm(rays, axis=1)).max()
    assert np.linalg.norm(a - b, axis=1).max() <= worst


def test_the_policy_makes_from_depth_the_cloud_it_was_trained_on(rgbd):
    """One code path: the preprocessor step on frame 0's decoded depth gives exactly the converted
    dataset's frame-0 cloud (what training reads)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.depth_step import DepthToPointCloudStep

    sidecar = json.loads((rgbd["cloud"] / DATASET_SIDECAR).read_text())
    step = DepthToPointCloudStep(**sidecar["depth_cloud"])
    depth = LeRobotDataset("local/rgbd", root=rgbd["rgbd"])[0]["observation.images.corner2_depth"]
    made = step.observation({"observation.images.corner2_depth": depth[None]})[POINT_CLOUD][0]
    trained_on = LeRobotDataset("local/cloud", root=rgbd["cloud"])[0][POINT_CLOUD]  # stored flat, row-major
    assert torch.equal(made, trained_on.reshape(made.shape))


@pytest.mark.slow
def test_stock_train_then_eval_from_depth_images(rgbd):
    tmp = rgbd["tmp"]
    run([str(BIN / "lerobot-train"), "--policy.type=x_dp3", "--dataset.repo_id=local/cloud",
         f"--dataset.root={rgbd['cloud']}", f"--output_dir={tmp / 'train'}", "--steps=2", "--batch_size=2",
         "--save_freq=2", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--wandb.enable=false", "--policy.action_head.down_dims=[32,64]",
         "--policy.action_head.num_inference_steps=2", "--policy.interaction.n_cond_steps=4"])  # fmt: skip
    ckpt = tmp / "train" / "checkpoints" / "last" / "pretrained_model"
    steps = [s["registry_name"] for s in json.loads((ckpt / "policy_preprocessor.json").read_text())["steps"]]
    assert steps.index("ximitator_depth_to_point_cloud") < steps.index("device_processor")
    common = [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--policy.device=cpu", "--env.type=x_metaworld",
              f"--env.task={TASK}", *[a.replace("--obs.", "--env.obs.") for a in OBS], "--eval.n_episodes=2",
              "--eval.batch_size=2", "--env.episode_length=12"]  # fmt: skip
    run([*common, f"--output_dir={tmp / 'eval'}"])
    overall = json.loads((tmp / "eval" / "eval_info.json").read_text())["overall"]
    assert overall["n_episodes"] == 2
    # the same checkpoint in an env that gives a point cloud, not depth: refused, naming the setting
    wrong = run(
        [*[a for a in common if a != "--env.obs.depth=true"], f"--output_dir={tmp / 'eval_wrong'}"], ok=False
    )
    assert wrong.returncode != 0 and "depth: trained with True, env has False" in wrong.stdout + wrong.stderr


def test_the_converter_refuses_a_calibration_of_cameras_the_dataset_lacks(rgbd, tmp_path):
    from lerobot_ximitator.data.depth_converter import DepthToCloudConfig, convert
    from lerobot_ximitator.data.writer import RecordDatasetConfig

    calibration = json.loads((rgbd["rgbd"] / CALIBRATION_FILE).read_text())
    wrist = tmp_path / "wrist.json"
    wrist.write_text(json.dumps({"cameras": {"wrist": calibration["cameras"]["corner2"]}}))
    out = RecordDatasetConfig(repo_id="local/x", root=str(tmp_path / "out"))
    with pytest.raises(
        ValueError,
        match=r"calibrates camera\(s\) \['wrist .*depth images: \['observation.images.corner2_depth'\]",
    ):
        convert(
            DepthToCloudConfig(
                repo_id="local/rgbd", root=str(rgbd["rgbd"]), calibration=str(wrist), output=out
            )
        )
    with pytest.raises(FileNotFoundError, match="pass the cameras' calibration with --calibration"):
        convert(DepthToCloudConfig(repo_id="local/cloud", root=str(rgbd["cloud"]), output=out))
    assert not (tmp_path / "out").exists()  # nothing written
