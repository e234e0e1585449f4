"""Several RGB cameras (``--obs.cameras``): settings, CLI, the env's observation and features, a recording."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import draccus
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, env_to_policy_features, preprocess_observation
from lerobot.utils.constants import OBS_IMAGE, OBS_IMAGES

import lerobot_ximitator.cli.record as record_cli
import lerobot_ximitator.data.writer as writer
from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record
from lerobot_ximitator.data.writer import dataset_features
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv, observation_space_for
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.features import DATASET_SIDECAR
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.presets import METAWORLD_CAMERAS, PRESETS
from lerobot_ximitator.observation.settings import settings_differences

TWO = ["corner2", "gripperPOV"]
KEYS = [f"{OBS_IMAGES}.corner2", f"{OBS_IMAGES}.gripperPOV"]


@dataclass
class _Cli:
    env: EnvConfig


# --------------------------------------------------------------------------------------
# Settings and CLI
# --------------------------------------------------------------------------------------


def test_cameras_setting_resolves_and_round_trips():
    default = ObservationConfig()
    assert default.cameras == [] and default.to_dict()["cameras"] == []
    assert all(ObservationConfig(preset=p).cameras == [] for p in PRESETS)
    assert ObservationConfig(cameras=None).cameras == ObservationConfig(cameras=[]).cameras == []
    assert ObservationConfig(cameras="corner2, gripperPOV").cameras == TWO
    assert ObservationConfig(cameras=("corner2", "gripperPOV")).cameras == TWO

    two = ObservationConfig(preset="dp3", cameras=TWO)
    assert two.to_dict()["cameras"] == TWO and two.camera_pos == [0.6, 0.295, 0.8]
    assert ObservationConfig.from_dict(two.to_dict()).to_dict() == two.to_dict()
    # A sidecar written before the field existed: no extra cameras.
    old = {k: v for k, v in default.to_dict().items() if k != "cameras"}
    assert ObservationConfig.from_dict(old).to_dict() == default.to_dict()
    # ... so eval notices a camera mismatch, and an old sidecar still matches a default env.
    assert settings_differences(old, default.to_dict()) == []
    assert settings_differences(old, ObservationConfig(cameras=TWO).to_dict()) == [
        "cameras: trained with [], env has ['corner2', 'gripperPOV']"
    ]
    assert settings_differences(ObservationConfig(cameras=TWO).to_dict(), two.to_dict()) != []


def test_unknown_or_repeated_cameras_are_clear_errors(monkeypatch, capsys):
    with pytest.raises(ValueError, match=r"Unknown camera\(s\) \['corner4'\].*'corner3'.*'gripperPOV'"):
        ObservationConfig(cameras=["corner2", "corner4"])
    with pytest.raises(ValueError, match="more than once"):
        ObservationConfig(cameras="gripperPOV,gripperPOV")
    with pytest.raises(ValueError, match="list of camera names"):
        ObservationConfig(cameras=[3])
    cfg = ObservationConfig()
    cfg.cameras = ["topView"]  # changed after construction: validate() (the env, the builder) rejects it
    with pytest.raises(ValueError, match="Unknown camera"):
        XMetaWorldEnv("reach-v3", obs=cfg)
    with pytest.raises(Exception) as exc:  # draccus wraps the config's ValueError
        draccus.parse(_Cli, args=["--env.type=x_metaworld", "--env.obs.cameras=[corner2,wrist]"])
    assert isinstance(exc.value.__cause__, ValueError) and "Unknown camera(s) ['wrist']" in str(
        exc.value.__cause__
    )
    monkeypatch.setattr(sys, "argv", ["lerobot-ximitator-record", "--obs.cameras=front"])
    with pytest.raises(SystemExit) as exc:
        record_cli.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Unknown camera(s) ['front']" in err and "behindGripper" in err


@pytest.mark.parametrize(
    "value",
    ["[corner2,gripperPOV]", "['corner2', 'gripperPOV']", "[corner2, gripperPOV]", "corner2,gripperPOV"],
)
def test_cli_syntax_and_env_features(value):
    assert draccus.parse(RecordConfig, args=[f"--obs.cameras={value}"]).obs.cameras == TWO
    env_cfg = draccus.parse(
        _Cli, args=["--env.type=x_metaworld", "--env.task=reach-v3", f"--env.obs.cameras={value}"]
    ).env
    assert isinstance(env_cfg, XMetaWorldEnvConfig) and env_cfg.obs.cameras == TWO
    assert env_cfg.features_map["pixels/corner2"] == KEYS[0] and "pixels" not in env_cfg.features_map
    pf = env_to_policy_features(env_cfg)
    assert [k for k in pf if k.startswith("observation.image")] == KEYS
    assert all(pf[k].shape == (3, 128, 128) for k in KEYS)


def test_default_features_are_unchanged_and_reloaded_features_follow_cameras():
    default = make_env_config("x_metaworld", task="reach-v3")
    assert default.features_map["pixels"] == OBS_IMAGE
    assert [k for k in env_to_policy_features(default) if k.startswith("observation.image")] == [OBS_IMAGE]
    # A config reloaded from JSON brings its saved features; those of other settings are dropped.
    two = XMetaWorldEnvConfig(
        task="reach-v3",
        obs=ObservationConfig(cameras=TWO, image_height=64, image_width=96),
        features=dict(default.features),
        features_map=dict(default.features_map),
    )
    assert "pixels" not in two.features and "pixels" not in two.features_map
    assert two.features["pixels/gripperPOV"].shape == (64, 96, 3)
    back = XMetaWorldEnvConfig(
        task="reach-v3", features=dict(two.features), features_map=dict(two.features_map)
    )
    assert not any(k.startswith("pixels/") for k in (*back.features, *back.features_map))
    assert back.features_map["pixels"] == OBS_IMAGE and back.features["pixels"].shape == (128, 128, 3)
    assert writer.IMAGE == OBS_IMAGE and writer.IMAGES == OBS_IMAGES


def test_space_and_dataset_features():
    o = ObservationConfig(cameras=["gripperPOV", "corner"], image_height=32, image_width=48)
    space = observation_space_for(o)["pixels"]
    assert list(space) == ["gripperPOV", "corner"]  # the configured order, not gymnasium's sorted one
    assert space["corner"].shape == (32, 48, 3) and space["corner"].dtype == np.uint8
    assert observation_space_for(ObservationConfig())["pixels"].shape == (128, 128, 3)
    for mode in ("video", "image"):
        feats = dataset_features(o, mode, 1)
        images = {k: v for k, v in feats.items() if k.startswith("observation.image")}
        assert list(images) == [f"{OBS_IMAGES}.gripperPOV", f"{OBS_IMAGES}.corner"]
        assert all(v["dtype"] == mode and tuple(v["shape"]) == (32, 48, 3) for v in images.values())
    assert not any("image" in k for k in dataset_features(o, "none", 1))


# --------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["reach-v3", "assembly-v3", "bin-picking-v3"])
def test_metaworld_cameras_are_the_models(task):
    from lerobot_ximitator.envs.metaworld_sim import make_metaworld_env

    env = make_metaworld_env(task)
    names = [env.model.camera(i).name for i in range(env.model.ncam)]
    env.close()
    assert sorted(names) == sorted(METAWORLD_CAMERAS)


def test_every_camera_is_upright(mw_builder):
    """Upright: of two points on a vertical line, the higher one is higher in the image.

    Projects the hand and the table point below it through each camera (MuJoCo image convention, as
    the raw render) and applies the builder's flip; ``topview`` looks straight down, so there the far
    side of the table (+y) must be at the top. Checks too that the images are the raw renders, flipped
    where the builder flips, and that a listed camera_name reuses the point cloud's render.
    """
    from lerobot_ximitator.envs.metaworld_sim import _FLIPPED_CAMERAS
    from lerobot_ximitator.observation.camera import camera_focal_px

    b = mw_builder("pick-place-v3", image_height=64, image_width=64, cameras=list(METAWORLD_CAMERAS))
    obs = b.build()
    assert list(obs["pixels"]) == list(METAWORLD_CAMERAS) and set(b.timings_ms) >= {"render", "cameras"}
    m, d, h = b.model, b.data, 64
    hand = d.body("hand").xpos.copy()
    for name in METAWORLD_CAMERAS:
        cid = b.image_cameras[name]
        image = obs["pixels"][name]
        assert image.shape == (h, h, 3) and image.dtype == np.uint8 and image.std() > 5
        b._renderer.update_scene(d, camera=cid)
        raw = b._renderer.render()
        flipped = name in _FLIPPED_CAMERAS
        np.testing.assert_array_equal(image, raw[::-1, ::-1] if flipped else raw)
        if name == "gripperPOV":
            continue  # rides on the hand, looking down: no up in its image
        pos, rot = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
        f = camera_focal_px(float(m.cam_fovy[cid]), h)

        def row(p, pos=pos, rot=rot, f=f, flipped=flipped):
            c = rot.T @ (np.asarray(p) - pos)
            v = (h - 1) / 2.0 - f * c[1] / -c[2]
            return (h - 1) - v if flipped else v

        if name == "topview":
            assert row([0.0, 0.9, 0.0]) < row([0.0, 0.5, 0.0]), name
        else:
            assert row(hand) < row([hand[0], hand[1], 0.0]), name


# --------------------------------------------------------------------------------------
# The eval env and a recording
# --------------------------------------------------------------------------------------


def test_two_camera_env_through_lerobot_preprocessing():
    cfg = make_env_config(
        "x_metaworld", task="reach-v3", episode_length=4, obs=ObservationConfig(cameras=TWO)
    )
    vec = make_env(cfg, n_envs=2)["reach-v3"][0]
    single = XMetaWorldEnv("reach-v3", episode_length=4)
    try:
        obs, _ = vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        obs, *_ = vec.step(np.zeros((2, 4), dtype=np.float32))
        assert list(obs["pixels"]) == TWO and obs["pixels"]["gripperPOV"].shape == (2, 128, 128, 3)
        batch = preprocess_observation(obs)
        assert set(batch) == {*KEYS, "observation.state", "observation.point_cloud"}
        for key in KEYS:
            assert batch[key].shape == (2, 3, 128, 128) and batch[key].dtype.is_floating_point
            assert float(batch[key].min()) >= 0.0 and float(batch[key].max()) <= 1.0
        assert (batch[KEYS[0]] - batch[KEYS[1]]).abs().mean() > 0.05  # two different views
        assert not np.array_equal(obs["pixels"]["corner2"][0], obs["pixels"]["corner2"][1])  # two seeds

        # corner2 and the point cloud are exactly what the default (one-camera) env gives.
        s_obs, _ = single.reset(seed=0)
        s_obs, *_ = single.step(np.zeros(4, dtype=np.float32))
        np.testing.assert_array_equal(obs["pixels"]["corner2"][0], s_obs["pixels"])
        np.testing.assert_array_equal(obs["point_cloud"][0], s_obs["point_cloud"])
        env = vec.envs[0].unwrapped
        assert env.observation_space.contains(
            {k: v[0] for k, v in obs.items() if k != "pixels"}
            | {"pixels": {c: obs["pixels"][c][0] for c in TWO}}
        )
        np.testing.assert_array_equal(vec.envs[0].render(), s_obs["pixels"])  # first camera
    finally:
        vec.close()
        single.close()


def test_two_camera_video_recording_loads(tmp_path: Path):
    root = tmp_path / "two_cams"
    obs = ObservationConfig(cameras=TWO, image_height=64, image_width=64, num_points=128)
    cfg = RecordConfig(
        task="reach-v3",
        num_episodes=2,
        seed=0,
        episode_length=80,
        steps_after_success=0,
        obs=obs,
        progress=False,
        dataset=RecordDatasetConfig(repo_id="local/two_cams", root=str(root), image_mode="video"),
    )
    summary = record(cfg)
    assert summary.kept == {"reach-v3": 2}
    ds = LeRobotDataset("local/two_cams", root=root)
    assert ds.num_episodes == 2 and sorted(ds.meta.video_keys) == sorted(KEYS)
    assert OBS_IMAGE not in ds.meta.features
    side = json.loads((root / DATASET_SIDECAR).read_text())
    assert side["obs"]["cameras"] == TWO and side["obs"] == obs.to_dict()

    last = ds.num_frames - 1
    for index in (0, last):
        item = ds[index]
        for key in KEYS:
            assert item[key].shape == (3, 64, 64) and item[key].dtype.is_floating_point
        assert (item[KEYS[0]] - item[KEYS[1]]).abs().mean() > 0.05
    # The decoded first frame is the env's (up to video compression), camera by camera.
    env = XMetaWorldEnv("reach-v3", obs=obs)
    first, _ = env.reset(seed=side["episodes"][0]["seed"])
    env.close()
    item = ds[0]
    for cam, key in zip(TWO, KEYS, strict=True):
        want = np.moveaxis(first["pixels"][cam], -1, 0).astype(np.float32) / 255.0
        got = item[key].numpy()
        other = item[KEYS[1 - KEYS.index(key)]].numpy()
        assert np.abs(got - want).mean() < 0.05 < np.abs(other - want).mean(), cam
