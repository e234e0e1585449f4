"""Observation settings travel with the checkpoint, so evaluation in a differently configured env fails clearly.

A point-cloud policy only works on observations made the way its training data was made: the same
camera, image size, crop box, number of points and state definition. The recorder writes these
settings into the dataset's sidecar (``meta/ximitator.json``, key ``"obs"``; recordings made before it
was renamed have ``meta/x_metaworld.json``, which is still read); a policy trained on that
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

from lerobot_ximitator.features import DATASET_SIDECAR, LEGACY_DATASET_SIDECARS
from lerobot_ximitator.observation.config import ObservationConfig

DEPTH_CLOUD_KEY = "depth_cloud"
"""Sidecar key of a dataset whose clouds were made from depth images: ``{"calibration", "settings"}``."""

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


def read_dataset_observation_settings(root: str | Path | None) -> dict[str, Any] | None:
    """The observation settings a dataset was recorded with, or None if it does not say.

    Raises ValueError if the sidecar file exists but is damaged (see :func:`read_dataset_sidecar`).
    """
    settings = (read_dataset_sidecar(root) or {}).get("obs")
    return resolved(settings) if isinstance(settings, dict) else None


def adopt_dataset_observation_settings(config: Any, dataset_meta: Any) -> None:
    """Training: copy the dataset's settings into ``config.observation_settings`` (checked at evaluation).

    ``dataset_meta`` is what lerobot-train passes to a policy's constructor (None when the policy is
    loaded for evaluation: the settings then come from the saved config).
    """
    root = getattr(dataset_meta, "root", None)
    settings = read_dataset_observation_settings(root)
    if settings is not None:
        config.observation_settings = settings
    depth_cloud = (read_dataset_sidecar(root) or {}).get(DEPTH_CLOUD_KEY)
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
