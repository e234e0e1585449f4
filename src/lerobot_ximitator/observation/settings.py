"""Observation settings travel with the checkpoint, so evaluation in a differently configured env fails clearly.

A point-cloud policy only works on observations made the way its training data was made: the same
camera, image size, crop box, number of points and state definition. The recorder writes these
settings into the dataset's ``meta/info.json``, in ``features["observation.state"]["info"]["ximitator"]``
(:func:`dataset_info`: every LeRobot dataset tool copies a feature's metadata, so the settings survive
``lerobot-edit-dataset``; recordings made before that have them only in the sidecar file
``meta/ximitator.json`` or ``meta/x_metaworld.json``, still read); a policy trained on that
dataset copies them into its config (``observation_settings``, saved in ``config.json``); the
env (``x_metaworld``, ``x_adroit``, ``x_fetch``) announces its own settings in every transition's ``info`` through its env
pre-processor (:class:`ObservationSettingsInfoStep`); and the policy compares the two at the first
step after every ``reset()``. ``--policy.check_observation_settings=false`` evaluates anyway.

Datasets without the file (made elsewhere) and envs that do not announce settings are not checked.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import InfoProcessorStep

from lerobot_ximitator.features import (
    DATASET_INFO_FEATURE,
    DATASET_INFO_KEY,
    DATASET_SIDECAR,
    LEGACY_DATASET_SIDECARS,
    POINT_CLOUD,
    point_cloud_shape,
)
from lerobot_ximitator.observation.config import ObservationConfig

DEPTH_CLOUD_KEY = "depth_cloud"
"""Sidecar key of a dataset whose clouds were made from depth images: ``{"calibration", "settings"}``."""

CARRIED_FIELDS = ("env_type", "obs", "obs_preset", "calibration", DEPTH_CLOUD_KEY)
"""Sidecar fields that policies and our tools need after any edit: also written into ``meta/info.json``
(:data:`~lerobot_ximitator.features.DATASET_INFO_KEY`). The rest of the sidecar (tasks, targets, each
episode's reset seed, provenance) describes one recording as it was made and stays in the file only."""

INFO_KEY = "x_observation_settings"
"""Key of the env's observation settings in a transition's / batch's ``info`` dict."""


def sidecar_path(root: str | Path) -> Path | None:
    """The sidecar file of the dataset at ``root``: :data:`~lerobot_ximitator.features.DATASET_SIDECAR`,
    or an older name of it, whichever exists first; None if the dataset has none."""
    for name in (DATASET_SIDECAR, *LEGACY_DATASET_SIDECARS):
        path = Path(root) / name
        if path.is_file():
            return path
    return None


def read_dataset_sidecar(root: str | Path | None) -> dict[str, Any] | None:
    """The sidecar of a local dataset (:func:`sidecar_path`) as a dict, or None if it has none.

    Raises ValueError if the file exists but is not a valid JSON object (a damaged dataset should
    not train silently without its settings).
    """
    if root is None:
        return None
    path = sidecar_path(root)
    if path is None:
        return None
    try:
        sidecar = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{path} is not a valid observation-settings file ({e}); re-record the dataset"
        ) from e
    if not isinstance(sidecar, dict):
        raise ValueError(
            f"{path} is not a valid observation-settings file (not a JSON object); re-record the dataset"
        )
    return sidecar


def carried_info(sidecar: dict[str, Any]) -> dict[str, Any]:
    """The :data:`CARRIED_FIELDS` of a sidecar: what goes into ``meta/info.json``."""
    return {k: sidecar[k] for k in CARRIED_FIELDS if sidecar.get(k) is not None}


def with_carried_info(info: dict[str, Any], sidecar: dict[str, Any]) -> dict[str, Any]:
    """``meta/info.json`` content ``info`` with the :data:`CARRIED_FIELDS` of ``sidecar`` put where every
    LeRobot dataset tool copies them (updated in place and returned)."""
    feature = info["features"].get(DATASET_INFO_FEATURE)
    if feature is None:
        raise ValueError(
            f"the dataset has no {DATASET_INFO_FEATURE!r} feature, which carries this package's settings "
            "in meta/info.json; record the robot's state"
        )
    feature["info"] = {**(feature.get("info") or {}), DATASET_INFO_KEY: carried_info(sidecar)}
    return info


def dataset_info(features: dict[str, Any] | None, root: str | Path | None = None) -> dict[str, Any]:
    """What this package knows about a dataset: its sidecar file's fields (if ``root`` has one), with
    the :data:`CARRIED_FIELDS` from ``meta/info.json``'s features (``features``: ``meta.features``) on top.

    After a ``lerobot-edit-dataset`` operation only ``meta/info.json``'s part remains; recordings made
    before it existed have only the file. ``features=None`` reads them from ``root``'s ``meta/info.json``.
    Empty dict when neither says anything. Raises ValueError if the entry or the sidecar is damaged.
    """
    if features is None and root is not None and (Path(root) / "meta" / "info.json").is_file():
        features = json.loads((Path(root) / "meta" / "info.json").read_text()).get("features")
    entry = ((features or {}).get(DATASET_INFO_FEATURE) or {}).get("info") or {}
    carried = entry.get(DATASET_INFO_KEY) if isinstance(entry, dict) else None
    if carried is not None and not isinstance(carried, dict):
        raise ValueError(
            f"meta/info.json: features[{DATASET_INFO_FEATURE!r}]['info'][{DATASET_INFO_KEY!r}] is not a JSON "
            "object; re-record the dataset (or remove that entry to train without the settings check)"
        )
    return {**(read_dataset_sidecar(root) or {}), **(carried or {})}


def read_dataset_observation_settings(
    features: dict[str, Any] | None, root: str | Path | None = None
) -> dict[str, Any] | None:
    """The observation settings a dataset was recorded with (:func:`dataset_info`), or None if it does not say."""
    settings = dataset_info(features, root).get("obs")
    return resolved(settings) if isinstance(settings, dict) else None


def adopt_dataset(config: Any, dataset_meta: Any) -> None:
    """Training: what a policy takes from its dataset's metadata, before it checks its features.

    The point cloud's (P, C) shape (a dataset stores it flat: :func:`~lerobot_ximitator.features.point_cloud_shape`),
    then the observation settings and depth-cloud recipe (:func:`adopt_dataset_observation_settings`).
    ``dataset_meta`` is what lerobot-train passes to a policy's constructor (None when loaded for evaluation).
    """
    if dataset_meta is None:
        return
    stored = (getattr(dataset_meta, "features", None) or {}).get(POINT_CLOUD)
    feature = (config.input_features or {}).get(POINT_CLOUD)
    if stored is not None and feature is not None and len(feature.shape) == 1:
        config.input_features[POINT_CLOUD] = PolicyFeature(type=feature.type, shape=point_cloud_shape(stored))
    adopt_dataset_observation_settings(config, dataset_meta)


def adopt_dataset_observation_settings(config: Any, dataset_meta: Any) -> None:
    """Training: copy the dataset's settings into ``config.observation_settings`` (checked at evaluation).

    ``dataset_meta`` is what lerobot-train passes to a policy's constructor (None when the policy is
    loaded for evaluation: the settings then come from the saved config).
    """
    if dataset_meta is None:
        return
    info = dataset_info(getattr(dataset_meta, "features", None), getattr(dataset_meta, "root", None))
    settings = info.get("obs")
    if isinstance(settings, dict):
        config.observation_settings = resolved(settings)
    if isinstance(info.get("env_type"), str) and hasattr(config, "dataset_env_type"):
        config.dataset_env_type = info["env_type"]
    depth_cloud = info.get(DEPTH_CLOUD_KEY)
    if depth_cloud is not None and hasattr(config, "depth_cloud"):
        config.depth_cloud = depth_cloud  # the preprocessor makes the cloud from depth the same way


def resolved(settings: dict[str, Any]) -> dict[str, Any]:
    """Settings with every field present: keys an older recorder did not write get the values it used.

    Goes through :meth:`ObservationConfig.from_dict` (missing keys take the ``default`` preset's values,
    which is what recordings made before a field existed used). Settings it does not understand are
    compared as they are.
    """
    try:
        return ObservationConfig.from_dict(dict(settings)).to_dict()
    except (TypeError, ValueError):
        return dict(settings)


def settings_differences(trained: dict[str, Any], env: dict[str, Any]) -> list[str]:
    """Human-readable differences ``"name: trained X, env Y"``, for every field of either (resolved) dict."""
    trained, env = resolved(trained), resolved(env)
    out = []
    for key in sorted(set(trained) | set(env)):
        a, b = trained.get(key, "<absent>"), env.get(key, "<absent>")
        if _normalised(a) != _normalised(b):
            out.append(f"{key}: trained with {a!r}, env has {b!r}")
    return out


def _normalised(value: Any) -> Any:
    # JSON turns tuples into lists; compare the two alike.
    if isinstance(value, (list, tuple)):
        return [_normalised(v) for v in value]
    if isinstance(value, dict):
        return {k: _normalised(v) for k, v in value.items()}
    return value


def check_observation_settings(trained: dict[str, Any] | None, batch: dict[str, Any], enabled: bool) -> None:
    """Raise ValueError if the env that made ``batch`` announces settings other than ``trained``.

    Args:
        trained: the policy config's ``observation_settings`` (None: unknown, nothing to check).
        batch: a pre-processed batch; the env's settings are in ``batch["info"][INFO_KEY]`` when the
            env's pre-processor added them.
        enabled: the policy config's ``check_observation_settings``.
    """
    if not enabled or trained is None:
        return
    info = batch.get("info")
    env = info.get(INFO_KEY) if isinstance(info, dict) else None
    if env is None:
        return
    diffs = settings_differences(trained, env)
    if diffs:
        raise ValueError(
            "the env's observation settings differ from the ones this policy was trained with:\n  "
            + "\n  ".join(diffs)
            + "\nConfigure the env like the training data (e.g. --env.obs.<name>=<trained value>), or pass "
            "--policy.check_observation_settings=false to evaluate anyway."
        )


@dataclass
class ObservationSettingsInfoStep(InfoProcessorStep):
    """Env pre-processor step: put the env's observation settings into every transition's ``info``."""

    settings: dict[str, Any] = field(default_factory=dict)

    def info(self, info: dict[str, Any]) -> dict[str, Any]:
        return {**info, INFO_KEY: self.settings}

    def get_config(self) -> dict[str, Any]:
        return {"settings": self.settings}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
