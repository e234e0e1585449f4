"""The policy preprocessor step that turns depth images into ``observation.point_cloud``.

Under ``lerobot-rollout`` a robot cannot emit a (P, 3) feature; it emits ``<cam>_depth`` images
(uint16 millimetres), and the policy's own saved preprocessor is the one hook that runs before
``select_action``. So a 3-D policy trained on an RGB-D dataset carries this step, with the cameras'
calibration and the crop and sampling settings in its saved config (``policy_preprocessor.json``: they
travel to the Hub with the checkpoint). It makes the cloud with
:class:`~lerobot_ximitator.observation.depth.DepthCloudMaker`, the same code that
``lerobot-ximitator-depth-to-cloud`` used on the training data, so training and acting see clouds made
the same way.

It accepts what each LeRobot path gives: ``torch.uint16`` (B, 1, H, W) millimetres from
``prepare_observation_for_inference`` (a robot), float32 (B, [T,] 1, H, W) millimetres from a dataset
(decoded 12-bit video: invalid pixels come back as 10 mm, below the default ``depth_min``), float
(B, H, W, 1) from ``lerobot-eval``'s ``preprocess_observation`` (an env). A batch that already holds
``observation.point_cloud`` (a converted dataset in training) passes through. The depth images are
removed from the observation once used: they are not policy inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs.types import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_IMAGES

from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.depth import (
    DEPTH_SUFFIX,
    CloudSettings,
    DepthCloudMaker,
    parse_calibration,
)


def depth_key(camera: str) -> str:
    """The observation key of a depth camera's image: ``observation.images.<camera>_depth``."""
    return f"{OBS_IMAGES}.{camera}{DEPTH_SUFFIX}"


def _to_hw(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """One frame's depth in any of LeRobot's layouts ((1, H, W), (H, W, 1), (H, W)) -> (H, W)."""
    if depth.shape == (height, width):
        return depth
    if depth.shape == (1, height, width) or depth.shape == (height, width, 1):
        return depth.reshape(height, width)
    return depth  # the maker names the camera and both sizes


@ProcessorStepRegistry.register(name="ximitator_depth_to_point_cloud")
@dataclass
class DepthToPointCloudStep(ObservationProcessorStep):
    """``observation.images.<cam>_depth`` (+ registered colour) -> ``observation.point_cloud`` (B, [T,] P, C).

    Attributes:
        calibration: ``{"cameras": {camera: CameraCalibration fields}}`` (the calibration file's content).
        settings: :class:`~lerobot_ximitator.observation.depth.CloudSettings` fields.
    """

    calibration: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._cameras = parse_calibration(self.calibration, "the depth step's calibration")
        self._maker = DepthCloudMaker(self._cameras, CloudSettings(**self.settings))

    @property
    def depth_keys(self) -> list[str]:
        return [depth_key(name) for name in self._maker.calibration]

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        keys = self.depth_keys
        if POINT_CLOUD in observation:  # a converted dataset: the cloud was made from these images already
            return {k: v for k, v in observation.items() if k not in keys}
        missing = [k for k in keys if k not in observation]
        if missing:
            present = sorted(k for k in observation if k.endswith(DEPTH_SUFFIX))
            raise ValueError(
                f"this policy makes its point cloud from {keys} (its calibration's cameras), but the observation "
                f"has no {missing}; depth images present: {present or 'none'}. Give the robot / env these depth "
                "cameras (RealSense use_depth=true; x_metaworld --env.obs.depth=true), or retrain with a "
                "calibration of the cameras you have."
            )
        first = observation[keys[0]]
        lead = tuple(first.shape[: first.ndim - 3]) if first.ndim >= 4 else ()
        frames = int(np.prod(lead)) if lead else 1
        device = first.device if isinstance(first, torch.Tensor) else None
        arrays = {k: _numpy(observation[k]).reshape(frames, *observation[k].shape[len(lead):]) for k in keys}  # fmt: skip
        colors = {}
        if self._maker.settings.use_rgb:
            for name, c in self._maker.calibration.items():
                key = f"{OBS_IMAGES}.{c.color}"
                if key not in observation:
                    raise ValueError(
                        f"use_rgb: the observation has no colour image {key!r} for depth camera {name!r}"
                    )
                colors[name] = _numpy(observation[key]).reshape(frames, *observation[key].shape[len(lead) :])
        clouds = []
        for i in range(frames):
            depths = {name: _to_hw(arrays[depth_key(name)][i], c.height, c.width)
                      for name, c in self._maker.calibration.items()}  # fmt: skip
            rgb = {name: _hwc(colors[name][i]) for name in colors} if colors else None
            clouds.append(self._maker.make(depths, rgb))
        cloud = (
            torch.from_numpy(np.stack(clouds)).reshape(*lead, *clouds[0].shape)
            if lead
            else torch.from_numpy(clouds[0])
        )
        out = {k: v for k, v in observation.items() if k not in keys}
        out[POINT_CLOUD] = cloud.to(device) if device is not None else cloud
        return out

    def get_config(self) -> dict[str, Any]:
        return {"calibration": self.calibration, "settings": self.settings}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        obs = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        for key in self.depth_keys:
            obs.pop(key, None)
        s = self._maker.settings
        obs[POINT_CLOUD] = PolicyFeature(type=FeatureType.STATE, shape=(s.num_points, s.point_dim))
        return {**features, PipelineFeatureType.OBSERVATION: obs}


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu()
        # numpy has no uint16 view of torch's; depth values fit int32 exactly
        return (value.to(torch.int32) if value.dtype == torch.uint16 else value).numpy()
    return np.asarray(value)


def _hwc(image: np.ndarray) -> np.ndarray:
    """A colour image (3, H, W) (LeRobot's decoded, float [0, 1]) or (H, W, 3) -> (H, W, 3)."""
    return (
        np.moveaxis(image, 0, -1)
        if image.ndim == 3 and image.shape[0] == 3 and image.shape[-1] != 3
        else image
    )
