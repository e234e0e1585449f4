"""lerobot-ximitator-viz: look at the data and at what a policy predicts.

Two uses, told apart by their flags:

* a dataset episode -> an animation (``.gif`` or ``.mp4``) of its point cloud, each target object's
  pose drawn as coordinate axes (red x, green y, blue z), the end-effector path (the first three state
  values, where the state names say they are a position) and the commanded motion as an arrow::

      lerobot-ximitator-viz --repo_id=local/door --root=data/door --episode=0 --output=outputs/viz/door_ep0.gif

  ``--frame_png=path.png --frame=40`` also saves one frame as a still.

* a checkpoint on an env -> the predicted pose chunks against the simulator's true poses over time,
  one coloured segment per executed chunk (``pose_chunks.png``), with the other pose diagnostics; it
  takes lerobot-ximitator-pose-eval's flags (it is that command)::

      lerobot-ximitator-viz --policy.path=outputs/.../pretrained_model --env.type=x_metaworld \\
          --env.task=door-open-v3 --eval.n_episodes=1 --eval.batch_size=1 --output_dir=outputs/viz/door

LeRobot's own ``lerobot-dataset-viz`` opens these datasets too; it shows the camera videos, ``action``
and ``observation.state``, but not ``observation.point_cloud`` or ``observation.object_pose``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_ximitator.animation import EpisodeData, animate
from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD, point_cloud_shape


@dataclass
class EpisodeVizConfig:
    """Animate one episode of a point-cloud dataset.

    Args:
        repo_id: the dataset id.
        root: its local folder (None: LeRobot's cache / the Hub).
        episode: episode index.
        output: the animation file, ``.gif`` (Pillow) or ``.mp4`` (FFmpeg).
        stride: draw every stride-th frame.
        fps: frames per second of the animation.
        axis_length: metres, length of the drawn pose axes.
        frame_png: also save frame ``frame`` (an index into the episode) as this PNG.
        frame: which frame ``frame_png`` shows.
    """

    repo_id: str = ""
    root: str | None = None
    episode: int = 0
    output: str = "outputs/viz/episode.gif"
    stride: int = 2
    fps: int = 10
    axis_length: float = 0.1
    frame_png: str | None = None
    frame: int = 0


def load_episode(cfg: EpisodeVizConfig) -> EpisodeData:
    """Read one episode's columns (no video decoding); ValueError if it has no point cloud."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not cfg.repo_id:
        raise ValueError(
            "pass --repo_id (and --root for a local dataset), or --policy.path to look at a checkpoint"
        )
    ds = LeRobotDataset(cfg.repo_id, root=cfg.root, episodes=[cfg.episode])
    features = ds.meta.features
    if POINT_CLOUD not in features:
        raise ValueError(f"{cfg.repo_id} has no '{POINT_CLOUD}' feature (it has {sorted(features)}): "
                         "lerobot-ximitator-viz animates point clouds; use lerobot-dataset-viz for camera datasets")  # fmt: skip
    rows = ds.hf_dataset.with_format("numpy")
    index = np.asarray(rows["episode_index"])
    keep = index == cfg.episode
    if not keep.any():
        raise ValueError(f"episode {cfg.episode} is not in {cfg.repo_id} ({ds.meta.total_episodes} episodes)")

    def column(key: str) -> np.ndarray | None:
        return np.stack(rows[key])[keep].astype(np.float32) if key in features else None

    clouds = column(POINT_CLOUD)
    clouds = clouds.reshape(len(clouds), *point_cloud_shape(features[POINT_CLOUD]))[..., :3]  # stored flat
    state = column("observation.state")
    names = (features.get("observation.state") or {}).get("names") or []
    is_position = len(names) >= 3 and [str(n)[-2:] for n in names[:3]] == [".x", ".y", ".z"]
    return EpisodeData(
        clouds=clouds,
        poses=column(OBJECT_POSE),
        ee_path=state[:, :3] if state is not None and is_position else None,
        actions=column("action"),
        title=f"{cfg.repo_id} episode {cfg.episode}",
    )


def animate_episode(data: EpisodeData, cfg: EpisodeVizConfig) -> Path:
    """Write the animation (and the optional still) that ``cfg`` asks for; returns the animation's path."""
    return animate(data, cfg.output, cfg.stride, cfg.fps, cfg.axis_length, cfg.frame_png, cfg.frame)


def main() -> None:
    if any(arg.startswith("--policy.") for arg in sys.argv[1:]):
        from lerobot_ximitator.cli.pose_eval import main as pose_eval_main

        pose_eval_main()  # writes pose_chunks.png with the other diagnostics
        return
    import draccus

    cfg = draccus.parse(EpisodeVizConfig)
    path = animate_episode(load_episode(cfg), cfg)
    print(f"animation: {path}" + (f"\nframe: {cfg.frame_png}" if cfg.frame_png else ""))


if __name__ == "__main__":
    main()
