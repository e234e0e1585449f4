"""lerobot-ximitator-viz on datasets (animation and still of the point cloud with the pose axes,
the clear errors) and what LeRobot's own lerobot-dataset-viz shows of our datasets."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from commands import run_command

from lerobot_ximitator.cli.viz import EpisodeVizConfig, animate_episode, load_episode

BIN = Path(sys.executable).parent


def _cfg(summary, tmp_path: Path, **kw) -> EpisodeVizConfig:
    cfg, summary = summary
    return EpisodeVizConfig(repo_id=cfg.dataset.repo_id, root=str(summary.root), **kw)


def test_an_episode_loads_with_its_clouds_poses_and_end_effector_path(recorded_dataset, tmp_path):
    data = load_episode(_cfg(recorded_dataset, tmp_path, episode=1))
    frames = len(data.clouds)
    assert frames > 10 and data.clouds.shape[2] == 3
    assert data.poses.shape[0] == frames and data.poses.shape[1] in (9, 18) and np.isfinite(data.poses).all()
    assert data.ee_path.shape == (frames, 3) and data.actions.shape == (frames, 4)
    first = load_episode(_cfg(recorded_dataset, tmp_path, episode=0))
    assert not np.array_equal(first.clouds[0], data.clouds[0])  # the episode asked for, not the first


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_the_animation_and_the_still_are_written(recorded_dataset, tmp_path, suffix):
    out = tmp_path / f"ep{suffix}"
    cfg = _cfg(
        recorded_dataset, tmp_path, output=str(out), stride=8, frame_png=str(tmp_path / "f.png"), frame=3
    )
    assert animate_episode(load_episode(cfg), cfg) == out
    assert out.stat().st_size > 1000 and (tmp_path / "f.png").stat().st_size > 1000
    assert not list(tmp_path.glob("*.part*"))


def test_bad_requests_are_clear_errors(recorded_dataset, tmp_path):
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        cfg = _cfg(recorded_dataset, tmp_path, output=str(tmp_path / "x.avi"))
        animate_episode(load_episode(cfg), cfg)
    with pytest.raises(ValueError, match="--frame must be in"):
        cfg = _cfg(
            recorded_dataset,
            tmp_path,
            output=str(tmp_path / "x.gif"),
            frame_png=str(tmp_path / "f.png"),
            frame=10**6,
        )
        animate_episode(load_episode(cfg), cfg)
    with pytest.raises(ValueError, match="--repo_id"):
        load_episode(EpisodeVizConfig())


def test_a_dataset_without_point_clouds_is_a_clear_error(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create("local/flat", fps=10, root=tmp_path / "flat", use_videos=False,
                               features={"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
                                         "action": {"dtype": "float32", "shape": (2,), "names": None}})  # fmt: skip
    for _ in range(3):
        ds.add_frame(
            {"observation.state": np.zeros(2, np.float32), "action": np.zeros(2, np.float32), "task": "t"}
        )
    ds.save_episode()
    ds.finalize()
    with pytest.raises(ValueError, match="no 'observation.point_cloud'.*lerobot-dataset-viz"):
        load_episode(EpisodeVizConfig(repo_id="local/flat", root=str(tmp_path / "flat")))


@pytest.mark.slow
def test_lerobot_dataset_viz_opens_our_dataset_without_the_cloud_or_the_poses(recorded_dataset, tmp_path):
    """LeRobot's viewer logs the cameras, action and state; it has no view for the point cloud or poses."""
    cfg, summary = recorded_dataset
    proc = run_command([str(BIN / "lerobot-dataset-viz"), "--repo-id", cfg.dataset.repo_id, "--root", str(summary.root),
                           "--episode-index", "0", "--mode", "local", "--save", "1", "--output-dir", str(tmp_path),
                           "--num-workers", "0"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    (rrd,) = tmp_path.glob("*.rrd")
    import rerun.recording

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        recording = rerun.recording.load_recording(str(rrd))
    entities = {c.entity_path for c in recording.schema().component_columns()}
    assert {"/action", "/state", "/observation.image"} <= entities, entities
    assert not any("point_cloud" in e or "object_pose" in e for e in entities)
