"""``lerobot-ximitator-record``: dataset contents, env/recorder agreement, atomicity, CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import RECORDED_EPISODES, RECORDED_SEED, RECORDED_TASK
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import lerobot_ximitator.data.recorder as recorder
from lerobot_ximitator.data.recorder import (
    SIDECAR,
    RecordConfig,
    RecordDatasetConfig,
    record,
    temp_dirs_for,
)
from lerobot_ximitator.envs.tasks import XMETAWORLD_FPS, task_description
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv
from lerobot_ximitator.pose import pose_feature_names


def _quick_cfg(root: Path, **kw) -> RecordConfig:
    """One reach-v3 episode without images: the cheapest real recording (~1 s)."""
    kw.setdefault("task", "reach-v3")
    kw.setdefault("num_episodes", 1)
    return RecordConfig(
        progress=False,
        dataset=RecordDatasetConfig(repo_id="local/quick", root=str(root), image_mode="none"),
        **kw,
    )


def _load(root: Path, repo_id: str) -> LeRobotDataset:
    return LeRobotDataset(repo_id, root=root)


def test_dataset_loads_with_expected_features(recorded_dataset):
    cfg, summary = recorded_dataset
    assert summary.kept == {RECORDED_TASK: RECORDED_EPISODES}
    ds = _load(summary.root, cfg.dataset.repo_id)
    assert ds.fps == XMETAWORLD_FPS
    assert ds.num_episodes == RECORDED_EPISODES and ds.num_frames == summary.frames
    f = ds.meta.features
    assert tuple(f["observation.point_cloud"]["shape"]) == (512, 3)
    assert f["observation.point_cloud"]["dtype"] == "float32"
    assert tuple(f["observation.state"]["shape"]) == (9,)
    assert tuple(f["observation.object_pose"]["shape"]) == (9,)
    assert f["observation.object_pose"]["names"] == pose_feature_names(1, frame="world")
    assert tuple(f["action"]["shape"]) == (4,)
    assert f["observation.image"]["dtype"] == "video"
    item = ds[0]
    assert item["observation.point_cloud"].shape == (512, 3)
    assert item["observation.image"].shape == (3, 128, 128)
    assert item["task"] == task_description(RECORDED_TASK)
    side = json.loads((summary.root / SIDECAR).read_text())
    assert side["obs"]["num_points"] == 512 and side["fps"] == XMETAWORLD_FPS
    assert not temp_dirs_for(summary.root)
    assert not (summary.root / "images").exists()


def test_recording_replays_in_the_eval_env(recorded_dataset):
    """Re-simulating episode 0 in a fresh eval env with the recorded actions reproduces every frame.

    This is both the env/recorder agreement check (same seed -> identical point cloud and state)
    and the pose check (recorded poses equal MuJoCo's body poses at that frame).
    """
    cfg, summary = recorded_dataset
    ds = _load(summary.root, cfg.dataset.repo_id)
    cols = ds.hf_dataset.with_format("numpy")
    ep = np.asarray(cols["episode_index"])
    idx = np.flatnonzero(ep == 0)
    pcs = np.stack(cols["observation.point_cloud"][idx[0] : idx[-1] + 1]).astype(np.float32)
    states = np.stack(cols["observation.state"][idx[0] : idx[-1] + 1])
    poses = np.stack(cols["observation.object_pose"][idx[0] : idx[-1] + 1])
    actions = np.stack(cols["action"][idx[0] : idx[-1] + 1])
    assert pcs.shape == (len(idx), 512, 3)

    env = XMetaWorldEnv(RECORDED_TASK, obs=cfg.obs, terminate_on_success=False)
    obs, info = env.reset(seed=RECORDED_SEED)  # episode 0 was the first (successful) attempt
    success = False
    for t in range(len(idx)):
        np.testing.assert_array_equal(pcs[t], obs["point_cloud"])
        np.testing.assert_array_equal(states[t], obs["agent_pos"])
        np.testing.assert_array_equal(poses[t], info["object_pose"])
        body = env.mw_env.data.body("obj")
        np.testing.assert_allclose(poses[t][:3], body.xpos, atol=1e-6)
        np.testing.assert_allclose(poses[t][3:6], body.xmat.reshape(3, 3)[:, 0], atol=1e-6)
        np.testing.assert_allclose(poses[t][6:9], body.xmat.reshape(3, 3)[:, 1], atol=1e-6)
        assert np.all(np.abs(actions[t]) <= 1.0)
        obs, _, _, _, info = env.step(actions[t])  # action[t] is applied after observation[t]
        success |= bool(info["is_success"])
    env.close()
    assert success


def test_interrupt_mid_episode_leaves_nothing(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    calls = {"n": 0}
    real_step = XMetaWorldEnv.step

    def flaky_step(self, action):
        calls["n"] += 1
        if calls["n"] == 8:
            raise KeyboardInterrupt
        return real_step(self, action)

    monkeypatch.setattr(XMetaWorldEnv, "step", flaky_step)
    with pytest.raises(KeyboardInterrupt):
        record(_quick_cfg(root))
    assert not root.exists()
    assert not temp_dirs_for(root)
    assert list(tmp_path.iterdir()) == []


def test_failure_after_saved_episodes_leaves_nothing(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    real = recorder.run_expert_episode
    calls = {"n": 0}

    def second_attempt_fails(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    monkeypatch.setattr(recorder, "run_expert_episode", second_attempt_fails)
    with pytest.raises(RuntimeError, match="simulated crash"):
        record(_quick_cfg(root, num_episodes=2))
    assert not root.exists() and not temp_dirs_for(root)


def test_rejects_failed_episodes(tmp_path, monkeypatch):
    real = recorder.run_expert_episode
    calls = {"n": 0}

    class Idle:
        def get_action(self, obs):
            return np.zeros(4, dtype=np.float32)

    def first_attempt_idle(env, policy, seed, *args, **kwargs):
        calls["n"] += 1
        return real(env, Idle() if calls["n"] == 1 else policy, seed, *args, **kwargs)

    monkeypatch.setattr(recorder, "run_expert_episode", first_attempt_idle)
    summary = record(_quick_cfg(tmp_path / "ds", episode_length=80))
    assert summary.rejected == {"reach-v3": 1} and summary.kept == {"reach-v3": 1}
    side = json.loads((summary.root / SIDECAR).read_text())
    assert side["rejected"] == {"reach-v3": 1}


def test_refuses_non_empty_root_unless_overwrite(tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "keep.txt").write_text("precious")
    with pytest.raises(FileExistsError, match="overwrite"):
        record(_quick_cfg(root))
    assert (root / "keep.txt").read_text() == "precious"
    summary = record(_quick_cfg(root, overwrite=True))
    assert not (root / "keep.txt").exists()
    assert _load(summary.root, "local/quick").num_episodes == 1
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_push_offline_keeps_local_dataset(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError, match=r"(?s)HF_HUB_OFFLINE.*kept at .*ds.*push_to_hub"):
        record(_quick_cfg(root, push_to_hub=True))
    assert _load(root, "local/quick").num_episodes == 1


def test_mixed_object_counts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="same number of target objects"):
        record(_quick_cfg(tmp_path / "ds", task="reach-v3,stick-pull-v3"))
    with pytest.raises(ValueError, match="not supported"):
        _quick_cfg(tmp_path / "ds", task="bake-bread-v3").tasks  # noqa: B018
    assert not (tmp_path / "ds").exists()


def test_cli_main(tmp_path, monkeypatch, capsys):
    root = tmp_path / "cli_ds"
    argv = [
        "lerobot-ximitator-record",
        "--task=reach-v3",
        "--num_episodes=1",
        "--seed=5",
        "--obs.num_points=128",
        "--obs.image_height=64",
        "--obs.image_width=64",
        "--dataset.repo_id=local/cli",
        f"--dataset.root={root}",
        "--dataset.image_mode=image",
        "--progress=false",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    recorder.main()
    out = capsys.readouterr().out
    assert "kept 1" in out and "frames/s" in out and str(root) in out
    ds = _load(root, "local/cli")
    assert ds.meta.features["observation.image"]["dtype"] == "image"
    assert tuple(ds.meta.features["observation.point_cloud"]["shape"]) == (128, 3)
    assert ds[0]["observation.image"].shape == (3, 64, 64)

    monkeypatch.setattr(sys, "argv", argv)  # same root again: refused, exit code 1
    with pytest.raises(SystemExit) as exc:
        recorder.main()
    assert exc.value.code == 1
    assert "not empty" in capsys.readouterr().err
