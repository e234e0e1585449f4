"""Pre/post-processors shared by the point-cloud policies (dp3, x_dp3).

Normalisation choice (all MIN_MAX to [-1, 1], as DP3 does, with two deliberate changes):

* ``observation.point_cloud``: one min/max per channel (x, y, z[, r, g, b]) over all points, so
  the cloud is scaled as a whole and keeps its geometry up to a per-axis scale. Per-point-index
  stats, shape (P, C), would mean nothing after farthest point sampling (the order of points is
  arbitrary); LeRobot 0.6.1 already pools them to (C,), and stats of shape (P, C) (other LeRobot
  versions, hand-made stats) are pooled here.
* ``observation.object_pose``: translations are min-max scaled per axis (with a range of at least
  ``MIN_TRANSLATION_RANGE`` metres, so an object that never moves along an axis does not blow up);
  the 6-d rotation entries get min = -1, max = 1, which makes their normalisation the identity: they
  stay columns of a rotation matrix, and the predicted rotation decodes with Gram-Schmidt as is.
* ``observation.state`` and ``action``: plain per-dimension min-max.

These adaptations live in :class:`PointCloudPoseNormalizerStep`, a ``NormalizerProcessorStep``
registered as ``ximitator_normalizer_processor``: it adapts whatever raw dataset stats it is given,
and saves the adapted stats with the processor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PolicyFeature
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines

from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD
from lerobot_ximitator.pose import POSE_DIM, num_objects

MIN_TRANSLATION_RANGE = 0.02
"""Smallest per-axis translation range (metres) used to normalise object poses."""


def reduce_point_cloud_stats(stats: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-point (P, C) stats -> per-channel (C,) stats. (C,) stats are returned unchanged."""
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
    """Rotation entries -> min -1 / max 1 (identity under MIN_MAX); translation range >= MIN_TRANSLATION_RANGE."""
    if "min" not in stats:
        return stats
    lo, hi = stats["min"].clone().float(), stats["max"].clone().float()
    n = num_objects(lo.shape[-1])
    for i in range(n):
        t = slice(i * POSE_DIM, i * POSE_DIM + 3)
        r = slice(i * POSE_DIM + 3, (i + 1) * POSE_DIM)
        center, half = (lo[t] + hi[t]) / 2, ((hi[t] - lo[t]) / 2).clamp_min(MIN_TRANSLATION_RANGE / 2)
        lo[t], hi[t] = center - half, center + half
        lo[r], hi[r] = -1.0, 1.0
    return {**stats, "min": lo, "max": hi}


@ProcessorStepRegistry.register(name="ximitator_normalizer_processor")
@dataclass
class PointCloudPoseNormalizerStep(NormalizerProcessorStep):
    """LeRobot's normaliser with point-cloud and object-pose stats adapted (see module docstring)."""

    def __post_init__(self):
        super().__post_init__()
        if POINT_CLOUD in self._tensor_stats:
            self._tensor_stats[POINT_CLOUD] = reduce_point_cloud_stats(self._tensor_stats[POINT_CLOUD])
        if OBJECT_POSE in self._tensor_stats:
            self._tensor_stats[OBJECT_POSE] = adapt_pose_stats(self._tensor_stats[OBJECT_POSE])


def make_point_cloud_pre_post_processors(
    config: PreTrainedConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    extra_features: dict[str, PolicyFeature] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> AddBatch -> Device -> Normalize, and Unnormalize -> Device(cpu).

    The step names are LeRobot's standard ones (``rename_observations_processor``,
    ``device_processor``, ...) so lerobot-eval's overrides apply. ``extra_features`` are normalised
    in addition to the config's inputs and outputs (X- policies: ``observation.object_pose``, a
    training target that is not a policy input).
    """
    features = {**config.input_features, **config.output_features, **(extra_features or {})}
    input_steps = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
        PointCloudPoseNormalizerStep(
            features=features, norm_map=config.normalization_mapping, stats=dataset_stats
        ),
    ]
    output_steps = [
        UnnormalizerProcessorStep(
            features=config.output_features, norm_map=config.normalization_mapping, stats=dataset_stats
        ),
        DeviceProcessorStep(device="cpu"),
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)


def find_normalizer(pipeline: PolicyProcessorPipeline) -> PointCloudPoseNormalizerStep:
    """The normaliser step of a pre-processor made by :func:`make_point_cloud_pre_post_processors`."""
    for step in pipeline.steps:
        if isinstance(step, PointCloudPoseNormalizerStep):
            return step
    raise ValueError("this pre-processor has no ximitator_normalizer_processor step")


def unnormalize_pose(pipeline: PolicyProcessorPipeline, pose: torch.Tensor) -> torch.Tensor:
    """Normalised (..., 9n) poses predicted by an X- policy -> metres and rotation-matrix columns."""
    stats = find_normalizer(pipeline)._tensor_stats[OBJECT_POSE]
    lo, hi = stats["min"].to(pose), stats["max"].to(pose)
    return (pose + 1) / 2 * (hi - lo) + lo
