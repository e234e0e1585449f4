"""What users saved with an earlier version still loads and acts the same.

``tests/artifacts/`` holds a recording and one tiny checkpoint per policy type (x_dp3 also in the
uni_aux and mba_cascade modes) written by an earlier commit (``tests/artifacts/PROVENANCE.md``), with
the actions, poses and training losses that commit computed from them. Renaming a module, a sidecar
file, a registered processor step or a state-dict key breaks this test, not a user's checkpoint.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from artifacts.make_artifacts import BACKBONE_PREFIX, CHECKPOINTS, expected_outputs, seeded_backbone
from safetensors.torch import load_file, save_file

ARTIFACTS = Path(__file__).parent / "artifacts"
DATASET = ARTIFACTS / "dataset" / "reach"

# Tolerance: the same float32 ops on another CPU (Intel vs AMD) or thread count may round differently
# in the last bits (reductions in other orders); a few denoising steps of a tiny UNet keep that far
# below 1e-4. A renamed key or a changed computation moves the values by orders of magnitude more.
ATOL, RTOL = 1e-4, 1e-4


def checkpoint(name: str, tmp_path: Path) -> Path:
    """The committed checkpoint, complete (x_act's seeded backbone put back), as a folder to load."""
    src = ARTIFACTS / "checkpoints" / name
    if CHECKPOINTS[name][0] != "x_act":
        return src
    dst = tmp_path / name
    shutil.copytree(src, dst)
    state = load_file(dst / "model.safetensors")
    assert not any(k.startswith(BACKBONE_PREFIX) for k in state)
    state.update(seeded_backbone())
    save_file(state, dst / "model.safetensors")
    return dst


def trained_with(name: str) -> dict | None:
    """The interaction settings ``name`` was trained with where loading it today gives others.

    The X- checkpoints here predate ``interaction.rest_past_prob``: they load with their policy's
    default since then (0.5 for x_rise and x_dp3; training only, their actions and poses are
    unchanged), but they were trained, and their expected loss computed, by the paper's rule (0),
    which is put back to compare that loss."""
    policy_type = CHECKPOINTS[name][0]
    saved = (ARTIFACTS / "checkpoints" / name / "config.json").read_text()
    if policy_type.startswith("x_") and "rest_past_prob" not in saved:
        return {"rest_past_prob": 0.0}
    return None


@pytest.mark.parametrize("name", sorted(CHECKPOINTS))
def test_saved_checkpoint_acts_as_when_saved(name: str, tmp_path: Path):
    path = checkpoint(name, tmp_path)
    expected = load_file(ARTIFACTS / "checkpoints" / name / "expected.safetensors")
    got = expected_outputs(path, DATASET, trained_with(name))
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        torch.testing.assert_close(
            got[key], value, atol=ATOL, rtol=RTOL, msg=lambda m, k=key: f"{name} {k}: {m}"
        )


def test_a_checkpoint_from_before_rest_past_prob_loads_with_its_policys_default():
    from lerobot.configs.policies import PreTrainedConfig

    import lerobot_ximitator  # noqa: F401

    checked = []
    for name, (policy_type, _) in CHECKPOINTS.items():
        saved = (ARTIFACTS / "checkpoints" / name / "config.json").read_text()
        if not policy_type.startswith("x_") or "rest_past_prob" in saved:
            continue
        config = PreTrainedConfig.from_pretrained(ARTIFACTS / "checkpoints" / name)
        assert config.interaction.rest_past_prob == (0.5 if policy_type in ("x_rise", "x_dp3") else 0.0), name
        checked.append(policy_type)
    assert {"x_rise", "x_dp3"} <= set(checked)  # the artifacts predate the option: the test is not empty


def test_saved_checkpoints_load_strictly(tmp_path: Path):
    """Every weight of a saved checkpoint finds its parameter (``from_pretrained`` is not strict by default)."""
    from lerobot.policies.factory import get_policy_class

    import lerobot_ximitator  # noqa: F401

    for name, (policy_type, _) in CHECKPOINTS.items():
        get_policy_class(policy_type).from_pretrained(checkpoint(name, tmp_path / "strict"), strict=True)


def test_saved_recording_keeps_its_observation_settings():
    """The recording's sidecar (an older file name) is still read, and matches what its checkpoints saved."""
    import json

    from lerobot_ximitator.observation.settings import read_dataset_observation_settings, settings_differences

    settings = read_dataset_observation_settings(None, DATASET)
    assert settings is not None and settings["num_points"] == 64 and settings["cameras"] == ["corner2"]
    for name in CHECKPOINTS:
        config = json.loads((ARTIFACTS / "checkpoints" / name / "config.json").read_text())
        if "observation_settings" in config:  # what the settings check compares: fields added since resolve
            assert settings_differences(config["observation_settings"], settings) == []
