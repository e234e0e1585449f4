"""Object poses for a ``lerobot-record`` recording made with the simulated robot (``lerobot-ximitator-add-sim-poses``).

A LeRobot robot emits no object pose (a robot has none; a real one gets them from labels), so
``x_metaworld_robot`` logs the simulator's true poses of every frame it observed, per episode, in its
log dir (``episodes.jsonl``, with ``robot.json``: task, observation settings, the depth camera's
calibration). This writes a copy of the recording with ``observation.object_pose`` from that log
(through :func:`~.object_pose.add_object_pose`, LeRobot's ``add_features``) and this package's sidecar
(observation settings, calibration, each episode's reset seed), atomically. The log's kept episodes
(re-recorded attempts left out) must match the recording's episodes frame for frame; a recording whose
episodes the CLI's timer cut is refused with the episodes that differ.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.data.object_pose import add_object_pose
from lerobot_ximitator.data.writer import (
    RecordDatasetConfig,
    resolve_root,
    staged_dataset,
    write_dataset_metadata,
)
from lerobot_ximitator.features import CALIBRATION_FILE


@dataclass
class AddSimPosesConfig:
    """Arguments of ``lerobot-ximitator-add-sim-poses``.

    Attributes:
        repo_id, root: the recording (``lerobot-record --robot.type=x_metaworld_robot``).
        log_dir: the robot's ``--robot.log_dir`` of that recording (it printed it when it disconnected).
        output: the new dataset (``--output.repo_id``, ``--output.root``).
        overwrite: replace a non-empty ``--output.root``.
    """

    repo_id: str = ""
    root: str | None = None
    log_dir: str = ""
    output: RecordDatasetConfig = field(
        default_factory=lambda: RecordDatasetConfig(repo_id="local/with_poses")
    )
    overwrite: bool = False


def read_robot_log(log_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """``(robot.json, the kept episodes of episodes.jsonl in order)``; clear errors if absent."""
    log_dir = Path(log_dir)
    robot, episodes = log_dir / "robot.json", log_dir / "episodes.jsonl"
    if not robot.is_file() or not episodes.is_file():
        raise FileNotFoundError(f"{log_dir} is not an x_metaworld_robot log (no robot.json / episodes.jsonl): pass "
                                "the --robot.log_dir of the recording")  # fmt: skip
    kept = [e for e in map(json.loads, episodes.read_text().splitlines()) if not e["rerecorded"]]
    return json.loads(robot.read_text()), kept


def add_sim_poses(cfg: AddSimPosesConfig) -> Path:
    """Write the recording's copy with poses and sidecar at ``--output.root``; returns that root."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not cfg.repo_id or not cfg.log_dir:
        raise ValueError("give the recording (--repo_id, --root) and the robot's log (--log_dir)")
    robot, episodes = read_robot_log(cfg.log_dir)
    ds = LeRobotDataset(cfg.repo_id, root=cfg.root)
    meta = ds.meta
    lengths = [
        int(b) - int(a)
        for a, b in zip(meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"], strict=True)
    ]
    logged = [e["frames"] for e in episodes]
    if lengths != logged:
        raise ValueError(
            f"{cfg.repo_id}'s episodes do not match the robot's log {cfg.log_dir}: frames per episode {lengths} "
            f"in the recording, {logged} in the log. Record with --dataset.episode_time_s long enough for the "
            "robot to end each episode and --dataset.reset_time_s=0 (docs/robot.md)."
        )
    poses = np.concatenate([np.asarray(e["object_pose"], np.float64) for e in episodes]).astype(np.float32)
    root = resolve_root(cfg.output)
    with staged_dataset(root, cfg.overwrite) as tmp:
        add_object_pose(ds, poses, output_dir=tmp, repo_id=cfg.output.repo_id)
        sidecar = {
            "env_type": "x_metaworld", "fps": meta.fps, "tasks": [robot["task"]],
            "targets": {robot["task"]: robot["targets"]}, "obs": robot["obs"], "obs_preset": robot["obs_preset"],
            "episodes": [{"episode_index": i, "task": robot["task"], "seed": e["seed"], "frames": e["frames"]}
                         for i, e in enumerate(episodes)],
            "source": {"lerobot_record": {"repo_id": cfg.repo_id, "root": str(meta.root)}, "robot_log": str(cfg.log_dir)},
        }  # fmt: skip
        extra = {}
        if "calibration" in robot:
            sidecar["calibration"] = robot["calibration"]
            extra[CALIBRATION_FILE] = robot["calibration"]
        write_dataset_metadata(tmp, sidecar, extra)
    return root
