"""Before ``lerobot-eval`` loads a checkpoint: does it fit the env? A clear error instead of a crash mid-rollout.

LeRobot 0.6.1's ``lerobot-eval`` builds the env, then the policy from its checkpoint, and learns that the
two do not fit only when a tensor does not: an x_dp3 trained on ``x_metaworld`` and evaluated in
``--env.type=x_fetch`` stops inside the normaliser with ``The size of tensor a (5) must match the size of
tensor b (9)``; a 14-d ALOHA checkpoint in a 4-d env stops on a state-dict size mismatch. This module
compares what the checkpoint reads and writes with what the env gives and takes, once, before the
policy is made, and raises a :class:`CheckpointEnvMismatch` that lists every differing feature and
setting and says how to fix it.

What is compared (:func:`fit_differences`): every input feature of the checkpoint's config (the
training-only ``observation.object_pose`` is never an input) against the env's features after
``--rename_map``, by key and shape; the action's shape; and, where the checkpoint knows how its
training observations were made and the env is one of this package's (``--env.obs.*``), those settings.
A policy that makes its cloud from depth images (``depth_cloud``) needs the depth cameras instead of a
cloud.

Scope: a checkpoint (``--policy.path``) of this package's policy types in any env, or of any policy type
in one of this package's env types. LeRobot's own policies in LeRobot's own envs are left to LeRobot.

How it is reached: ``lerobot-eval`` calls ``make_policy`` by the name it imported from
``lerobot.policies.factory``; :func:`install` wraps that name there and in ``lerobot.scripts.lerobot_eval``
when that module is loaded (it is, when LeRobot imports this package as a plugin at the start of
``lerobot-eval``). The wrapper checks only calls that pass an env config (``lerobot-train`` passes a
dataset's metadata instead).
"""

from __future__ import annotations

import functools
import logging
import sys
from typing import Any

from lerobot.configs import FeatureType, PolicyFeature

from lerobot_ximitator.depth_step import depth_key
from lerobot_ximitator.features import OBJECT_POSE, POINT_CLOUD
from lerobot_ximitator.observation.settings import settings_differences

logger = logging.getLogger(__name__)
_WRAPPED = "_ximitator_checks_env"
_OWN_PACKAGE = "lerobot_ximitator."


class CheckpointEnvMismatch(ValueError):
    """A checkpoint's features or observation settings do not fit the env it is evaluated in."""


def _ours(obj: Any) -> bool:
    return any(klass.__module__.startswith(_OWN_PACKAGE) for klass in type(obj).__mro__)


def _shape(feature: PolicyFeature | None) -> tuple[int, ...] | None:
    return None if feature is None else tuple(int(s) for s in feature.shape)


def env_policy_features(env_cfg: Any, rename_map: dict[str, str] | None = None) -> dict[str, PolicyFeature]:
    """The features a policy sees from ``env_cfg`` (LeRobot's ``env_to_policy_features``, images (C, H, W)),
    with ``rename_map`` (env key -> policy key) applied as lerobot-eval's rename step applies it."""
    from lerobot.envs.utils import env_to_policy_features

    features = env_to_policy_features(env_cfg)
    rename_map = rename_map or {}
    return {rename_map.get(key, key): feature for key, feature in features.items()}


def fit_differences(policy_cfg: Any, env_cfg: Any, rename_map: dict[str, str] | None = None) -> list[str]:
    """Every way the checkpoint config ``policy_cfg`` does not fit ``env_cfg``, one line each ([] if it fits).

    ``policy_cfg`` must hold the checkpoint's own features (``input_features`` / ``output_features`` as
    saved), i.e. be read before ``make_policy`` replaces the outputs with the env's.
    """
    env = env_policy_features(env_cfg, rename_map)
    given = ", ".join(f"{k} {_shape(f)}" for k, f in env.items() if f.type is not FeatureType.ACTION)
    out = []
    needed = dict(policy_cfg.input_features or {})
    needed.pop(OBJECT_POSE, None)  # a training target, never an input (X- configs move it out already)
    depth_cloud = getattr(policy_cfg, "depth_cloud", None)
    if depth_cloud:  # the cloud is made from these depth cameras by the policy's preprocessor
        needed.pop(POINT_CLOUD, None)
        for camera in (depth_cloud.get("calibration") or {}).get("cameras") or {}:
            key = depth_key(camera)
            if key not in env:
                out.append(
                    f"{key}: the policy makes its point cloud from this depth camera; the env has none"
                )
    for key, feature in needed.items():
        if key not in env:
            out.append(f"{key}: trained on {_shape(feature)}, the env does not give it (it gives {given})")
        elif _shape(env[key]) != _shape(feature):
            out.append(f"{key}: trained on {_shape(feature)}, the env gives {_shape(env[key])}")
    for key, feature in (policy_cfg.output_features or {}).items():
        if feature.type is not FeatureType.ACTION:
            continue
        if key not in env:
            out.append(f"{key}: trained on {_shape(feature)}, the env takes no '{key}'")
        elif _shape(env[key]) != _shape(feature):
            out.append(f"{key}: trained on {_shape(feature)}, the env takes {_shape(env[key])}")
    trained = getattr(policy_cfg, "observation_settings", None)
    env_obs = getattr(env_cfg, "obs", None)
    if trained and env_obs is not None and getattr(policy_cfg, "check_observation_settings", True):
        out += [f"--env.obs.{line}" for line in settings_differences(trained, env_obs.to_dict())]
    return out


def check_checkpoint_fits_env(
    policy_cfg: Any, env_cfg: Any, rename_map: dict[str, str] | None = None
) -> None:
    """Raise :class:`CheckpointEnvMismatch` listing :func:`fit_differences`, if there are any."""
    diffs = fit_differences(policy_cfg, env_cfg, rename_map)
    if not diffs:
        return
    env_type = getattr(env_cfg, "type", type(env_cfg).__name__)
    trained_in = getattr(policy_cfg, "dataset_env_type", None)
    where = f"--env.type={trained_in}" if trained_in else "the env type its training data came from"
    lines = [
        f"this {policy_cfg.type} checkpoint does not fit --env.type={env_type} "
        f"(--env.task={getattr(env_cfg, 'task', None)}):",
        *(f"  {d}" for d in diffs),
        *([f"It was trained on a recording of --env.type={trained_in}."] if trained_in else []),
        f"Evaluate it in {where} with the observation settings it was trained with (--env.obs.<name>=<trained "
        "value>; --env.observation_height/width for LeRobot's aloha), map renamed keys with --rename_map, or "
        "train on a recording of this env.",
    ]
    if any(d.startswith("--env.obs.") for d in diffs):
        lines.append("(--policy.check_observation_settings=false skips the --env.obs lines only.)")
    raise CheckpointEnvMismatch("\n".join(lines))


def _applies(policy_cfg: Any, env_cfg: Any) -> bool:
    return bool(getattr(policy_cfg, "pretrained_path", None)) and (_ours(policy_cfg) or _ours(env_cfg))


def _checking(make_policy: Any) -> Any:
    if getattr(make_policy, _WRAPPED, False):
        return make_policy

    @functools.wraps(make_policy)
    def make_policy_checked(cfg: Any, ds_meta: Any = None, env_cfg: Any = None, rename_map: Any = None):
        if env_cfg is not None and ds_meta is None and _applies(cfg, env_cfg):
            try:
                diffs = fit_differences(cfg, env_cfg, rename_map)
            except Exception as e:  # an env whose features LeRobot cannot list: LeRobot's own path decides
                logger.warning("could not compare the checkpoint with %s's features (%s)", env_cfg.type, e)
            else:
                if diffs:
                    check_checkpoint_fits_env(cfg, env_cfg, rename_map)
        return make_policy(cfg, ds_meta=ds_meta, env_cfg=env_cfg, rename_map=rename_map)

    setattr(make_policy_checked, _WRAPPED, True)
    return make_policy_checked


def install() -> None:
    """Wrap ``make_policy`` in ``lerobot.policies.factory`` and, if loaded, ``lerobot.scripts.lerobot_eval``."""
    import lerobot.policies.factory as factory

    factory.make_policy = _checking(factory.make_policy)
    eval_script = sys.modules.get("lerobot.scripts.lerobot_eval")
    if eval_script is not None and hasattr(eval_script, "make_policy"):
        eval_script.make_policy = _checking(eval_script.make_policy)


def check_eval_compatibility() -> None:
    """Fail loudly if LeRobot stops calling ``make_policy(cfg=..., env_cfg=..., rename_map=...)`` in eval."""
    import inspect

    import lerobot.scripts.lerobot_eval as eval_script
    from lerobot.policies.factory import make_policy

    params = list(inspect.signature(make_policy).parameters)
    if params[:4] != ["cfg", "ds_meta", "env_cfg", "rename_map"]:
        raise RuntimeError(f"lerobot.policies.factory.make_policy's parameters changed: {params}")
    source = inspect.getsource(eval_script.eval_main)
    if "make_policy(" not in source or "env_cfg=cfg.env" not in source:
        raise RuntimeError(
            "lerobot-eval no longer calls make_policy(..., env_cfg=cfg.env): eval_check misses it"
        )
