"""An RGB-D LeRobot dataset -> the same demos with ``observation.point_cloud`` (``lerobot-ximitator-depth-to-cloud``).

The 3-D policies read ``observation.point_cloud`` (P, 3) or (P, 6). A LeRobot RGB-D dataset (what
``lerobot-record`` writes from a RealSense with ``use_depth=True``, or ``lerobot-ximitator-record
--obs.depth=true``) holds ``observation.images.<cam>_depth`` instead. This makes every frame's cloud
from its depth images, as LeRobot decodes them for training (millimetres from the 12-bit depth video),
with :class:`~lerobot_ximitator.observation.depth.DepthCloudMaker` and the cameras' calibration, and
writes a new dataset (atomically, :class:`~.writer.DatasetWriter`) with the cloud, the state, the
actions, the object poses where present, and (``keep_images``) the colour images; the depth videos
are left out (the cloud replaces them in training).

Its sidecar records how (``"depth_cloud"``: calibration and settings). A policy trained on it copies
that into its config, and its saved preprocessor makes the cloud from a robot's or an env's depth
images the same way at inference (:mod:`lerobot_ximitator.depth_step`), so training and acting see
clouds made by one piece of code.

Cloud settings left unset come from the recording's own observation settings where the recording has
them (our simulators: the crop box and number of points), else from
:class:`~lerobot_ximitator.observation.depth.CloudSettings`' defaults.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.data.writer import DatasetWriter, RecordDatasetConfig, resolve_root
from lerobot_ximitator.features import (
    CALIBRATION_FILE,
    DATASET_INFO_FEATURE,
    DATASET_INFO_KEY,
    POINT_CLOUD,
    point_cloud_feature,
)
from lerobot_ximitator.observation.depth import (
    DEPTH_SUFFIX,
    CameraCalibration,
    CloudSettings,
    DepthCloudMaker,
    load_calibration,
    parse_calibration,
)
from lerobot_ximitator.observation.settings import DEPTH_CLOUD_KEY, dataset_info

LEROBOT_FRAME_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
"""Columns LeRobotDataset writes itself: never copied as features."""


@dataclass
class CloudFlags:
    """``--cloud.*``: any :class:`CloudSettings` field; unset ones come from the recording or the defaults."""

    num_points: int | None = None
    depth_min: float | None = None
    depth_max: float | None = None
    crop_min: list[float] | None = None
    crop_max: list[float] | None = None
    crop_rotation: list[float] | None = None
    use_rgb: bool | None = None
    fps_bucket_height: int | None = None
    pixel_stride: int | None = None
    """None: :class:`CloudSettings`' own rule (1 below 480 rows, 2 for 640x480)."""


@dataclass
class DepthToCloudConfig:
    """Arguments of ``lerobot-ximitator-depth-to-cloud``.

    Attributes:
        repo_id, root: the RGB-D dataset (``root`` None: ``$HF_LEROBOT_HOME/<repo_id>``).
        calibration: the calibration file (docs/rgbd.md); default: the dataset's ``meta/calibration.json``.
        cloud: crop, range and sampling of the cloud.
        output: the new dataset (``--output.repo_id``, ``--output.root``, ``--output.image_mode`` for the
            colour images kept with ``keep_images``).
        keep_images: copy the colour images too (they are re-encoded); default: the cloud, state, actions
            and poses only (faster to write and to train on).
        overwrite: replace a non-empty ``--output.root``.
        progress: show a progress bar.
    """

    repo_id: str = ""
    root: str | None = None
    calibration: str | None = None
    cloud: CloudFlags = field(default_factory=CloudFlags)
    output: RecordDatasetConfig = field(
        default_factory=lambda: RecordDatasetConfig(repo_id="local/point_cloud")
    )
    keep_images: bool = False
    overwrite: bool = False
    progress: bool = True


def cloud_settings(flags: CloudFlags, sidecar: dict[str, Any] | None) -> CloudSettings:
    """The flags given, else a simulator recording's own crop and points (``"obs"``, world-frame crop), else defaults."""
    values: dict[str, Any] = {}
    obs = (sidecar or {}).get("obs") or {}
    if obs.get("crop_frame", "world") == "world" and not obs.get("crop_pixel_offset"):
        for name in ("num_points", "crop_min", "crop_max", "crop_rotation", "use_rgb", "fps_bucket_height"):
            if name in obs:
                values[name] = obs[name]
    for f in fields(CloudFlags):
        if getattr(flags, f.name) is not None:
            values[f.name] = getattr(flags, f.name)
    return CloudSettings(**values)


@dataclass
class DepthToCloudSummary:
    root: Path
    episodes: int
    frames: int
    wall_s: float

    def format(self) -> str:
        return (f"Converted {self.episodes} episodes, {self.frames} frames in {self.wall_s:.1f} s "
                f"({self.frames / max(self.wall_s, 1e-9):.1f} frames/s) -> {self.root}")  # fmt: skip


def find_calibration(
    given: str | None, root: Path, sidecar: dict[str, Any], repo_id: str
) -> tuple[dict[str, CameraCalibration], str]:
    """The cameras' calibration of the dataset at ``root``: the ``given`` file, else its
    ``meta/calibration.json``, else the copy in its ``meta/info.json``. Returns (calibration, where from)."""
    calib_file = Path(given) if given else root / CALIBRATION_FILE
    if given is not None or calib_file.is_file():
        return load_calibration(calib_file), str(calib_file)
    if sidecar.get("calibration"):
        # meta/calibration.json does not survive lerobot-edit-dataset; the copy in meta/info.json does
        source = f"{root}/meta/info.json (features.{DATASET_INFO_FEATURE}.info.{DATASET_INFO_KEY})"
        return parse_calibration(sidecar["calibration"], source), source
    raise FileNotFoundError(
        f"{repo_id} has no {CALIBRATION_FILE}: pass the cameras' calibration with --calibration=<file> "
        "(intrinsics and camera-to-base pose per camera; docs/rgbd.md)"
    )


def convert(cfg: DepthToCloudConfig) -> DepthToCloudSummary:
    """Write the point-cloud copy of ``cfg.repo_id`` (see the module docstring)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    if not cfg.repo_id:
        raise ValueError(
            "give the RGB-D dataset: --repo_id=<user>/<name> (and --root=<folder> for a local one)"
        )
    src = LeRobotDataset(cfg.repo_id, root=cfg.root)
    src_root = Path(src.root)
    features = src.meta.features
    sidecar = dataset_info(features, src_root)
    calibration, calib_source = find_calibration(cfg.calibration, src_root, sidecar, cfg.repo_id)
    depth_keys = {name: f"observation.images.{name}{DEPTH_SUFFIX}" for name in calibration}
    unknown = [f"{name} ({key})" for name, key in depth_keys.items() if key not in features]
    if unknown:
        present = sorted(k for k in features if k.endswith(DEPTH_SUFFIX))
        raise ValueError(f"{calib_source} calibrates camera(s) {unknown} that {cfg.repo_id} does not have; its depth "
                         f"images: {present or 'none'}. Calibrate the dataset's cameras (by their names).")  # fmt: skip
    settings = cloud_settings(cfg.cloud, sidecar)
    maker = DepthCloudMaker(calibration, settings)
    color_keys = {name: f"observation.images.{c.color}" for name, c in calibration.items() if c.color}
    if settings.use_rgb and any(key not in features for key in color_keys.values()):
        raise ValueError(f"use_rgb: {cfg.repo_id} lacks a colour image of {sorted(color_keys.values())}")

    out_features = {POINT_CLOUD: point_cloud_feature(settings.num_points, settings.point_dim)}
    image_keys = []
    for key, ft in features.items():
        if key in LEROBOT_FRAME_KEYS or key in depth_keys.values():
            continue
        if ft["dtype"] in ("video", "image"):
            if not cfg.keep_images or ft.get("info", {}).get("is_depth_map"):
                continue
            ft = {**ft, "dtype": cfg.output.image_mode}
            image_keys.append(key)
        out_features[key] = {k: v for k, v in ft.items() if k in ("dtype", "shape", "names", "info")}
    if cfg.keep_images and cfg.output.image_mode == "none" and image_keys:
        raise ValueError("--keep_images=true with --output.image_mode=none: choose video or image")

    root = resolve_root(cfg.output)
    t0 = time.perf_counter()
    writer = DatasetWriter(
        root, cfg.output, src.meta.fps, out_features, src.meta.robot_type or "unknown", cfg.overwrite
    )
    with writer:
        episodes = src.meta.episodes
        bar = tqdm(total=src.meta.total_frames, desc="frames", unit="fr", disable=not cfg.progress)
        for ep in range(src.meta.total_episodes):
            start, end = int(episodes["dataset_from_index"][ep]), int(episodes["dataset_to_index"][ep])
            frames = []
            for i in range(start, end):
                item = src[i]
                depths = {name: item[key].numpy() for name, key in depth_keys.items()}
                colors = (
                    {name: item[key].numpy() for name, key in color_keys.items()}
                    if settings.use_rgb
                    else None
                )
                frame = {POINT_CLOUD: maker.make(depths, colors).reshape(-1), "task": item["task"]}
                for key in out_features:
                    if key == POINT_CLOUD:
                        continue
                    value = item[key].numpy()
                    frame[key] = _to_hwc_uint8(value) if key in image_keys else value
                frames.append(frame)
                bar.update(1)
            writer.add_episode(frames)
        bar.close()
        new_sidecar = {
            **sidecar,
            DEPTH_CLOUD_KEY: {
                "calibration": {"cameras": {n: c.to_dict() for n, c in calibration.items()}},
                "settings": asdict(settings),
            },  # fmt: skip
            "source": {
                **(sidecar.get("source") or {}),
                "depth_to_cloud": {"repo_id": cfg.repo_id, "root": str(src_root)},
            },
        }
        new_sidecar.pop("calibration", None)  # in depth_cloud now
        writer.commit(new_sidecar)
    return DepthToCloudSummary(root, src.meta.total_episodes, writer.frames, time.perf_counter() - t0)


def _to_hwc_uint8(image: np.ndarray) -> np.ndarray:
    """LeRobot's decoded colour image (3, H, W) float in [0, 1] -> (H, W, 3) uint8, as a frame is written."""
    if image.ndim == 3 and image.shape[0] in (1, 3) and image.shape[-1] not in (1, 3):
        image = np.moveaxis(image, 0, -1)
    if image.dtype != np.uint8:
        image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    return image
