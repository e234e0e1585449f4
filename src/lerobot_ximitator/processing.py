"""Pre/post-processors shared by this package's policies (dp3, x_dp3, x_act).

Each policy keeps its base's normalisation modes per feature type (``normalization_mapping``: DP3
MIN_MAX everywhere, ACT MEAN_STD), with these adaptations (DP3's modes shown):

* ``observation.point_cloud``: one min/max per channel (x, y, z[, r, g, b]) over all points, so
  the cloud is scaled as a whole and keeps its geometry up to a per-axis scale. Per-point-index
  stats, shape (P, C), would mean nothing after farthest point sampling (the order of points is
  arbitrary). A dataset stores clouds flat, (P*C,) per frame, so LeRobot's stats are per entry; they
  are pooled here (LeRobot 0.6.1 pools the (P, C) column of older recordings itself; (P, C) stats from
  elsewhere are pooled here too), and the flat clouds of a training batch are restored to (..., P, C)
  before they are normalised.
* ``observation.object_pose``: always MIN_MAX, whatever the policy's mapping says (the pose head
  samples in [-1, 1] and the rotation part must stay rotation-matrix columns): translations are
  min-max scaled per axis (with a range of at least
  ``MIN_TRANSLATION_RANGE`` metres, so an object that never moves along an axis does not blow up);
  the 6-d rotation entries get min = -1, max = 1, which makes their normalisation the identity: they
  stay columns of a rotation matrix, and the predicted rotation decodes with Gram-Schmidt as is.
* ``observation.state`` and ``action``: plain per-dimension min-max.

These adaptations live in :class:`PointCloudPoseNormalizerStep`, a ``NormalizerProcessorStep``
registered as ``ximitator_normalizer_processor``: it adapts whatever raw dataset stats it is given,
and saves the adapted stats with the processor.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DataProcessorPipeline,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import to_tensor
from lerobot.processor.factory import make_policy_processor_pipelines

from lerobot_ximitator.depth_step import DepthToPointCloudStep
from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD
from lerobot_ximitator.pose import POSE_DIM, num_objects

MIN_TRANSLATION_RANGE = 0.02
"""Smallest per-axis translation range (metres) used to normalise object poses."""


def unflatten_point_cloud(points: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """A dataset's flat clouds (..., P*C) -> (..., P, C); clouds already (..., P, C) are returned as they are."""
    num_points, channels = shape
    if tuple(points.shape[-2:]) == (num_points, channels) or points.shape[-1] != num_points * channels:
        return points
    return points.reshape(*points.shape[:-1], num_points, channels)


def reduce_point_cloud_stats(
    stats: dict[str, torch.Tensor], shape: tuple[int, int] | None = None
) -> dict[str, torch.Tensor]:
    """Per-point stats -> per-channel (C,) stats. (C,) stats are returned unchanged.

    Per-point stats are (P, C), or (P*C,) for a dataset that stores its clouds flat (``shape``: the
    cloud's (P, C), needed to tell those from (C,) stats).
    """
    stats = dict(stats)
    flat = shape is not None and "min" in stats and stats["min"].ndim == 1
    if flat and stats["min"].numel() == shape[0] * shape[1] != shape[1]:
        for key in ("min", "max", "mean", "std"):
            if key in stats:
                stats[key] = stats[key].reshape(shape)
    out = dict(stats)
    if "min" in stats and stats["min"].ndim == 2:
        out["min"] = stats["min"].amin(dim=0)
        out["max"] = stats["max"].amax(dim=0)
    if "mean" in stats and stats["mean"].ndim == 2:
        mean = stats["mean"]
        out["mean"] = mean.mean(dim=0)
        if "std" in stats:  # law of total variance over the point index
            out["std"] = ((stats["std"] ** 2).mean(dim=0) + mean.var(dim=0, unbiased=False)).sqrt()
    for key in ("q01", "q10", "q50", "q90", "q99", "count"):
        out.pop(key, None)  # per-point quantiles cannot be pooled exactly; MIN_MAX does not use them
    return out


def adapt_pose_stats(stats: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rotation entries -> min -1 / max 1 (identity under MIN_MAX); translation range >= MIN_TRANSLATION_RANGE.

    Exactly idempotent (bit for bit), because stats are adapted again whenever they are reloaded:
    axes whose range already meets the floor (up to float rounding) are left untouched.
    """
    if "min" not in stats:
        return stats
    lo, hi = stats["min"].clone().float(), stats["max"].clone().float()
    n = num_objects(lo.shape[-1])
    for i in range(n):
        t = slice(i * POSE_DIM, i * POSE_DIM + 3)
        r = slice(i * POSE_DIM + 3, (i + 1) * POSE_DIM)
        narrow = (hi[t] - lo[t]) < MIN_TRANSLATION_RANGE * (1 - 1e-4)
        center = (lo[t] + hi[t]) / 2
        lo[t] = torch.where(narrow, center - MIN_TRANSLATION_RANGE / 2, lo[t])
        hi[t] = torch.where(narrow, center + MIN_TRANSLATION_RANGE / 2, hi[t])
        lo[r], hi[r] = -1.0, 1.0
    return {**stats, "min": lo, "max": hi}


def _as_float_tensors(stats: dict[str, Any]) -> dict[str, Any]:
    """One feature's stats with array-like entries as float32 CPU tensors (counts and others untouched)."""
    out = {}
    for name, value in stats.items():
        if name in ("min", "max", "mean", "std") or name.startswith("q"):
            out[name] = torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value)
            out[name] = out[name].detach().to("cpu", torch.float32)
        else:
            out[name] = value
    return out


def adapt_stats(
    stats: dict[str, dict[str, Any]] | None, point_cloud_shape: tuple[int, int] | None = None
) -> dict[str, dict[str, Any]]:
    """Raw dataset stats -> the stats X-Imitator normalises with (idempotent).

    ``observation.point_cloud`` is pooled over points (:func:`reduce_point_cloud_stats`) and
    ``observation.object_pose`` gets identity rotations and a translation floor
    (:func:`adapt_pose_stats`); every other feature is returned as it is.
    """
    out = dict(stats or {})
    if POINT_CLOUD in out:
        out[POINT_CLOUD] = reduce_point_cloud_stats(_as_float_tensors(out[POINT_CLOUD]), point_cloud_shape)
    if OBJECT_POSE in out:
        out[OBJECT_POSE] = adapt_pose_stats(_as_float_tensors(out[OBJECT_POSE]))
    return out


def _features_from_json(features: dict[str, Any]) -> dict[str, PolicyFeature]:
    return {
        key: ft
        if isinstance(ft, PolicyFeature)
        else PolicyFeature(type=FeatureType(ft["type"]), shape=tuple(ft["shape"]))
        for key, ft in (features or {}).items()
    }


@ProcessorStepRegistry.register(name="ximitator_normalizer_processor")
@dataclass
class PointCloudPoseNormalizerStep(NormalizerProcessorStep):
    """LeRobot's normaliser with point-cloud and object-pose stats adapted (see module docstring).

    The adaptation is applied to ``self.stats`` itself, not only to the tensors built from it:
    LeRobot rebuilds ``_tensor_stats`` from ``self.stats`` whenever the input's device or dtype
    differs (``to()``), and when stats are passed explicitly (fine-tuning overrides). Adapting at the
    source means ``to()``, ``state_dict()``, ``from_pretrained`` and overrides all see the same stats.

    Args (beyond LeRobot's):
        target_features: features normalised in addition to ``features`` that are training targets,
            not policy inputs (``observation.object_pose`` of X- policies). Kept apart so that
            lerobot-train's fine-tuning override, which resets ``features`` to the policy's inputs and
            outputs, does not drop them.
    """

    target_features: dict[str, PolicyFeature] = field(default_factory=dict)

    # lerobot-train's fine-tuning path overrides the step named `normalizer_processor` (LeRobot's own
    # normaliser); this step answers to that key (see `install_override_alias`).
    _ximitator_override_key = "normalizer_processor"

    def __post_init__(self):
        self.target_features = _features_from_json(self.target_features)
        self.features = {**_features_from_json(self.features), **self.target_features}
        self.stats = adapt_stats(self.stats, self._point_cloud_shape())
        super().__post_init__()

    def _point_cloud_shape(self) -> tuple[int, int] | None:
        """The policy's (P, C) cloud, or None without one."""
        feature = self.features.get(POINT_CLOUD)
        return tuple(feature.shape) if feature is not None and len(feature.shape) == 2 else None

    def _apply_transform(
        self, tensor: torch.Tensor, key: str, feature_type: FeatureType, *, inverse: bool = False
    ) -> torch.Tensor:
        if key == POINT_CLOUD and (shape := self._point_cloud_shape()) is not None:
            # A dataset stores clouds flat (lerobot_ximitator.features.point_cloud_feature); the
            # policy, like the env, sees (P, C). Restored here, where the per-channel stats apply.
            tensor = unflatten_point_cloud(tensor, shape)
        if key != OBJECT_POSE:
            return super()._apply_transform(tensor, key, feature_type, inverse=inverse)
        # LeRobot picks the mode by feature type; the pose is MIN_MAX for every policy (module docstring).
        mapped = self.norm_map
        self.norm_map = {**mapped, feature_type: NormalizationMode.MIN_MAX}
        try:
            return super()._apply_transform(tensor, key, feature_type, inverse=inverse)
        finally:
            self.norm_map = mapped

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        super().load_state_dict(state)
        # Checkpoints written by this step hold adapted stats already (adaptation is idempotent);
        # stats from anywhere else are adapted here, and kept adapted for later `to()` calls.
        self.stats = adapt_stats(self.stats, self._point_cloud_shape())
        self._tensor_stats = to_tensor(self.stats, device=self.device, dtype=self.dtype)
        self._reshape_visual_stats()

    def get_config(self) -> dict[str, Any]:
        config = super().get_config()
        config["features"] = {k: v for k, v in config["features"].items() if k not in self.target_features}
        config["target_features"] = {
            key: {"type": ft.type.value, "shape": list(ft.shape)} for key, ft in self.target_features.items()
        }
        return config


def make_pre_post_processors(
    config: PreTrainedConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    target_features: dict[str, PolicyFeature] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> AddBatch -> [DepthToPointCloud] -> Device -> Normalize, and Unnormalize -> Device(cpu).

    The step names are LeRobot's standard ones (``rename_observations_processor``,
    ``device_processor``, ...) so lerobot-eval's overrides apply. ``target_features`` are normalised
    in addition to the config's inputs and outputs (X- policies: ``observation.object_pose``, a
    training target that is not a policy input). The normaliser starts on the policy's device, so
    the first batch does not move (and rebuild) its stats. A config with ``depth_cloud`` (a dataset made
    from depth images) gets the step that makes the cloud from a robot's or env's depth images.
    """
    depth_cloud = getattr(config, "depth_cloud", None)
    input_steps = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        # On the CPU, before the device step: the cloud is made with NumPy (depth_step.py).
        *([DepthToPointCloudStep(**depth_cloud)] if depth_cloud else []),
        DeviceProcessorStep(device=config.device),
        PointCloudPoseNormalizerStep(
            features={**config.input_features, **config.output_features},
            target_features=dict(target_features or {}),
            norm_map=config.normalization_mapping,
            stats=dataset_stats,
            device=config.device,
        ),
    ]
    output_steps = [
        UnnormalizerProcessorStep(
            features=config.output_features, norm_map=config.normalization_mapping, stats=dataset_stats
        ),
        DeviceProcessorStep(device="cpu"),
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)


# --------------------------------------------------------------------------------------------
# LeRobot adapter: override keys
# --------------------------------------------------------------------------------------------
# LeRobot matches processor overrides to saved steps by registry name. lerobot-train's fine-tuning
# path (`--policy.path=...`) overrides `normalizer_processor` with the new dataset's stats; ours is
# registered as `ximitator_normalizer_processor` (registering it as `normalizer_processor` would
# replace LeRobot's normaliser for every policy). The alias below lets a step class declare the key it
# answers to, so the override reaches our step and goes through the same adaptation as fresh stats.

_ORIGINAL_RESOLVE_STEP_CLASS = DataProcessorPipeline._resolve_step_class.__func__


def _resolve_step_class_with_alias(cls, step_entry: dict[str, Any]) -> tuple[type, str]:
    step_class, step_key = _ORIGINAL_RESOLVE_STEP_CLASS(cls, step_entry)
    return step_class, getattr(step_class, "_ximitator_override_key", None) or step_key


def install_override_alias() -> None:
    """Make saved X-Imitator normaliser steps answer to LeRobot's ``normalizer_processor`` override key."""
    DataProcessorPipeline._resolve_step_class = classmethod(_resolve_step_class_with_alias)


def check_lerobot_processor_compatibility() -> None:
    """Raise RuntimeError if the pipeline loader no longer resolves override keys where we hook it."""
    params = list(inspect.signature(_ORIGINAL_RESOLVE_STEP_CLASS).parameters)
    source = inspect.getsource(DataProcessorPipeline._build_steps_from_config)
    if params != ["cls", "step_entry"] or "_resolve_step_class(" not in source:
        raise RuntimeError(
            "LeRobot's DataProcessorPipeline no longer resolves step override keys in _resolve_step_class; "
            "update lerobot_ximitator.processing.install_override_alias for this LeRobot version "
            "(fine-tuning with --policy.path would otherwise fail or skip the stats adaptation)"
        )


def find_normalizer(pipeline: PolicyProcessorPipeline) -> PointCloudPoseNormalizerStep:
    """The normaliser step of a pre-processor made by :func:`make_pre_post_processors`."""
    for step in pipeline.steps:
        if isinstance(step, PointCloudPoseNormalizerStep):
            return step
    raise ValueError("this pre-processor has no ximitator_normalizer_processor step")


def unnormalize_pose(pipeline: PolicyProcessorPipeline, pose: torch.Tensor) -> torch.Tensor:
    """Normalised (..., 9n) poses predicted by an X- policy -> metres and rotation-matrix columns."""
    stats = find_normalizer(pipeline)._tensor_stats[OBJECT_POSE]
    lo, hi = stats["min"].to(pose), stats["max"].to(pose)
    return (pose + 1) / 2 * (hi - lo) + lo


def normalize_pose(pipeline: PolicyProcessorPipeline, pose: torch.Tensor) -> torch.Tensor:
    """(..., 9n) poses in metres and rotation-matrix columns -> the policy's normalised pose space
    (the inverse of :func:`unnormalize_pose`)."""
    stats = find_normalizer(pipeline)._tensor_stats[OBJECT_POSE]
    lo, hi = stats["min"].to(pose), stats["max"].to(pose)
    return (pose - lo) / (hi - lo) * 2 - 1


install_override_alias()
