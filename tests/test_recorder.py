"""``lerobot-ximitator-record``: dataset contents, env/recorder agreement, atomicity, CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import RECORDED_EPISODES, RECORDED_SEED, RECORDED_TASK
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import lerobot_ximitator.cli.record as record_cli
import lerobot_ximitator.data.recorder as recorder
import lerobot_ximitator.data.writer as writer
from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record, run_expert_episode
from lerobot_ximitator.data.writer import recover_interrupted_install, temp_dirs_for
from lerobot_ximitator.envs.tasks import XMETAWORLD_FPS, expert_policy_name, task_description
from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv
from lerobot_ximitator.features import DATASET_SIDECAR, point_cloud_shape
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.settings import carried_info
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


def _sidecar(root: Path) -> dict:
    return json.loads((root / DATASET_SIDECAR).read_text())


def _episode_columns(root: Path, repo_id: str, episode: int) -> dict[str, np.ndarray]:
    """Point clouds, states, poses and actions of one recorded episode, as stacked arrays."""
    ds = _load(root, repo_id)
    cols = ds.hf_dataset.with_format("numpy")
    idx = np.flatnonzero(np.asarray(cols["episode_index"]) == episode)
    keys = ("observation.point_cloud", "observation.state", "observation.object_pose", "action")
    out = {k: np.stack(cols[k][idx[0] : idx[-1] + 1]) for k in keys}
    cloud = point_cloud_shape(ds.meta.features["observation.point_cloud"])  # stored flat, row-major
    out["observation.point_cloud"] = out["observation.point_cloud"].reshape(len(idx), *cloud)
    return out


def test_dataset_loads_with_expected_features(recorded_dataset):
    cfg, summary = recorded_dataset
    assert summary.kept == {RECORDED_TASK: RECORDED_EPISODES}
    ds = _load(summary.root, cfg.dataset.repo_id)
    assert ds.fps == XMETAWORLD_FPS
    assert ds.num_episodes == RECORDED_EPISODES and ds.num_frames == summary.frames
    f = ds.meta.features
    assert tuple(f["observation.point_cloud"]["shape"]) == (512 * 3,)  # stored flat, row-major
    assert point_cloud_shape(f["observation.point_cloud"]) == (512, 3)
    assert f["observation.point_cloud"]["dtype"] == "float32"
    assert tuple(f["observation.state"]["shape"]) == (9,)
    assert tuple(f["observation.object_pose"]["shape"]) == (9,)
    assert f["observation.object_pose"]["names"] == pose_feature_names(1, frame="world")
    assert tuple(f["action"]["shape"]) == (4,)
    assert f["observation.image"]["dtype"] == "video"
    item = ds[0]
    assert item["observation.point_cloud"].shape == (512 * 3,)
    assert item["observation.image"].shape == (3, 128, 128)
    assert item["task"] == task_description(RECORDED_TASK)
    side = json.loads((summary.root / DATASET_SIDECAR).read_text())
    assert side["obs"]["num_points"] == 512 and side["fps"] == XMETAWORLD_FPS
    # what policies need travels in meta/info.json too, where LeRobot's dataset tools copy it
    assert (
        f["observation.state"]["info"]["ximitator"] == carried_info(side)
        and carried_info(side)["obs"] == side["obs"]
    )
    assert side["obs"] == cfg.obs.to_dict() and side["obs_preset"] == "default"
    assert [e["episode_index"] for e in side["episodes"]] == list(range(RECORDED_EPISODES))
    assert sum(e["frames"] for e in side["episodes"]) == ds.num_frames
    assert {e["task"] for e in side["episodes"]} == {RECORDED_TASK}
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
    pcs = pcs.reshape(len(pcs), *point_cloud_shape(ds.meta.features["observation.point_cloud"]))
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


def test_recorded_seed_reproduces_the_episode(recorded_dataset):
    """The sidecar's seed of episode k, in a fresh eval env with the task's expert, gives episode k again.

    Episode 1 was recorded in an env that had already run episode 0: reproducing it from scratch checks
    both the recorded seed and that nothing carries over between episodes of one env.
    """
    import metaworld.policies

    cfg, summary = recorded_dataset
    entry = _sidecar(summary.root)["episodes"][1]
    assert entry["episode_index"] == 1 and entry["task"] == RECORDED_TASK
    rec = _episode_columns(summary.root, cfg.dataset.repo_id, 1)
    env = XMetaWorldEnv(
        entry["task"],
        obs=ObservationConfig.from_dict(_sidecar(summary.root)["obs"]),
        terminate_on_success=False,
    )
    obs, info = env.reset(seed=entry["seed"])
    np.testing.assert_array_equal(obs["point_cloud"], rec["observation.point_cloud"][0])
    np.testing.assert_array_equal(obs["agent_pos"], rec["observation.state"][0])
    np.testing.assert_array_equal(info["object_pose"], rec["observation.object_pose"][0])
    policy = getattr(metaworld.policies, expert_policy_name(entry["task"]))()
    ok, frames = run_expert_episode(env, policy, entry["seed"], cfg.steps_after_success, with_image=False)
    env.close()
    assert ok and len(frames) == entry["frames"] == len(rec["action"])
    np.testing.assert_array_equal(np.stack([f["action"] for f in frames]), rec["action"])
    np.testing.assert_array_equal(
        np.stack([f["observation.point_cloud"] for f in frames]),  # dataset frames: flat clouds
        rec["observation.point_cloud"].reshape(len(frames), -1),
    )


def _interrupt_second_replace_in_install(monkeypatch, error: type[BaseException]) -> dict[str, int]:
    """Make the second ``os.replace`` inside ``_install`` raise ``error`` (the new dataset's rename)."""
    real_replace, real_install = os.replace, writer._install
    calls = {"n": 0}

    def flaky_replace(src, dst):
        calls["n"] += 1
        if calls["n"] == 2:
            raise error()
        return real_replace(src, dst)

    def install(*args, **kwargs):
        with monkeypatch.context() as m:
            m.setattr(os, "replace", flaky_replace)
            return real_install(*args, **kwargs)

    monkeypatch.setattr(writer, "_install", install)
    return calls


def test_interrupt_between_the_two_renames_keeps_the_old_dataset(tmp_path, monkeypatch, capsys):
    """Ctrl-C after the old dataset was renamed aside and before the new one is renamed in.

    Before the fix this left nothing at the root (the old one hidden as ``.ds.old-*``, the new one
    deleted).
    """
    root = tmp_path / "ds"
    record(_quick_cfg(root, seed=0))
    calls = _interrupt_second_replace_in_install(monkeypatch, KeyboardInterrupt)
    with pytest.raises(KeyboardInterrupt):
        record(_quick_cfg(root, seed=5, overwrite=True))
    assert calls["n"] >= 2, "the interrupt must hit the install's second rename"
    assert root.is_dir(), f"nothing at the root; left: {sorted(p.name for p in tmp_path.iterdir())}"
    assert _sidecar(root)["seed"] == 0 and _load(root, "local/quick").num_episodes == 1  # the old one
    assert not temp_dirs_for(root) and [p.name for p in tmp_path.iterdir()] == ["ds"]
    assert "nothing was written" in capsys.readouterr().out


_KILL_DURING_INSTALL = """
import os, signal, sys
import lerobot_ximitator.data.writer as writer
from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record

real_replace, real_install, calls = os.replace, writer._install, [0]

def replace_then_die(src, dst):
    calls[0] += 1
    if calls[0] == 2:  # the old dataset is aside, the new one not yet in place
        os.kill(os.getpid(), signal.SIGKILL)
    return real_replace(src, dst)

def install(*args, **kwargs):
    os.replace = replace_then_die
    return real_install(*args, **kwargs)

writer._install = install
record(RecordConfig(task="reach-v3", num_episodes=1, seed=5, overwrite=True, progress=False,
                    dataset=RecordDatasetConfig(repo_id="local/quick", root=sys.argv[1], image_mode="none")))
"""


def test_kill_between_the_two_renames_is_recovered_by_the_next_run(tmp_path, capsys):
    """SIGKILL (no handler runs) at the dangerous point; the next recording into the root restores it."""
    root = tmp_path / "ds"
    record(_quick_cfg(root, seed=0))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_KILL_DURING_INSTALL), str(root)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == -9, proc.stderr[-2000:]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert not root.exists() and any(n.startswith(".ds.old-") for n in left), left  # the dangerous state
    # The next run (here without --overwrite) first restores the old dataset, then refuses the root.
    with pytest.raises(FileExistsError, match="not empty"):
        record(_quick_cfg(root, seed=9))
    assert "restored the previous dataset" in capsys.readouterr().out
    assert _sidecar(root)["seed"] == 0 and _load(root, "local/quick").num_episodes == 1
    assert not temp_dirs_for(root) and [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_recovery_cleans_leftovers_and_spares_live_recordings(tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "data.txt").write_text("installed")
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead_pid = int(dead.stdout)  # has exited
    old = tmp_path / f".ds.old-{dead_pid}-aaaa0000"  # the install committed, its cleanup was killed
    old.mkdir()
    unfinished = tmp_path / f".ds.recording-{dead_pid}-bbbb0000"  # a killed recording
    (unfinished / "meta").mkdir(parents=True)
    live = tmp_path / f".ds.recording-{os.getppid()}-cccc0000"  # a recording of a process that still runs
    live.mkdir()
    done = recover_interrupted_install(root)
    assert len(done) == 2 and not old.exists() and not unfinished.exists()
    assert live.exists() and (root / "data.txt").read_text() == "installed"
    assert recover_interrupted_install(root) == []  # idempotent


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
    side = json.loads((summary.root / DATASET_SIDECAR).read_text())
    assert side["rejected"] == {"reach-v3": 1}
    # The rejected attempt consumed seed 0: episode 0 is seed 1, and that seed gives its first frame.
    rec = _episode_columns(summary.root, "local/quick", 0)
    assert side["episodes"] == [
        {"episode_index": 0, "task": "reach-v3", "seed": 1, "frames": len(rec["action"])}
    ]
    env = XMetaWorldEnv("reach-v3", obs=ObservationConfig.from_dict(side["obs"]))
    obs, info = env.reset(seed=side["episodes"][0]["seed"])
    env.close()
    np.testing.assert_array_equal(obs["point_cloud"], rec["observation.point_cloud"][0])
    np.testing.assert_array_equal(info["object_pose"], rec["observation.object_pose"][0])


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
        "--obs.preset=dp3",
        "--obs.num_points=128",
        "--obs.image_height=64",
        "--obs.image_width=64",
        "--dataset.repo_id=local/cli",
        f"--dataset.root={root}",
        "--dataset.image_mode=image",
        "--progress=false",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    record_cli.main()
    out = capsys.readouterr().out
    assert "kept 1" in out and "frames/s" in out and str(root) in out
    ds = _load(root, "local/cli")
    assert ds.meta.features["observation.image"]["dtype"] == "image"
    assert point_cloud_shape(ds.meta.features["observation.point_cloud"]) == (128, 3)
    assert ds[0]["observation.image"].shape == (3, 64, 64)
    assert ds.meta.features["observation.state"]["names"][0] == "hand.x"  # dp3's state
    side = _sidecar(root)
    want = ObservationConfig(preset="dp3", num_points=128, image_height=64, image_width=64)
    assert side["obs"] == want.to_dict() and side["obs_preset"] == "dp3"
    assert side["episodes"] == [{"episode_index": 0, "task": "reach-v3", "seed": 5, "frames": ds.num_frames}]

    monkeypatch.setattr(sys, "argv", argv)  # same root again: refused, exit code 1
    with pytest.raises(SystemExit) as exc:
        record_cli.main()
    assert exc.value.code == 1
    assert "not empty" in capsys.readouterr().err

    monkeypatch.setattr(sys, "argv", [argv[0], "--obs.preset=dp2", f"--dataset.root={tmp_path / 'x'}"])
    with pytest.raises(SystemExit) as exc:  # a bad setting: the reason, not draccus's wrapper
        record_cli.main()
    assert exc.value.code == 2
    assert "Unknown observation preset 'dp2'" in capsys.readouterr().err
