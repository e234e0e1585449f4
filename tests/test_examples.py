"""Every script of examples/ runs, at its ``--tiny`` size where it has one: record -> train -> evaluate
from Python (01), adding poses to a dataset and training on it (02), a custom select_action loop
that reads current_pose (03, on 01's checkpoint) and the Hub push (04, network captured)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import hub_capture
import pytest
from commands import captured_run

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *args: str) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], env=env, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout


def test_the_examples_are_the_ones_the_readme_lists():
    names = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert names == [
        "01_record_train_eval.py",
        "02_add_poses_and_train.py",
        "03_custom_loop.py",
        "04_push_to_hub.py",
    ]
    readme = (EXAMPLES.parent / "README.md").read_text()
    assert all(f"examples/{n}" in readme for n in names)


@pytest.fixture(scope="module")
def example_01(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ex01")
    stdout = run_example("01_record_train_eval.py", f"--out={out}", "--tiny")
    assert "success rate:" in stdout and "over 1 episodes" in stdout
    return out


@pytest.mark.slow
def test_01_records_trains_and_evaluates(example_01):
    ckpt = example_01 / "train" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == "x_dp3"
    assert json.loads((example_01 / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


@pytest.mark.slow
def test_02_adds_poses_and_trains(tmp_path):
    run_example("02_add_poses_and_train.py", f"--out={tmp_path}", "--tiny")
    info = json.loads((tmp_path / "mine_pose" / "meta" / "info.json").read_text())
    assert info["features"]["observation.object_pose"]["shape"] == [9]
    assert (
        "observation.object_pose"
        not in json.loads((tmp_path / "mine" / "meta" / "info.json").read_text())["features"]
    )
    config = json.loads(
        (tmp_path / "train" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text()
    )
    assert config["type"] == "x_dp3" and config["pose_feature"]["shape"] == [
        9
    ]  # trained with the added poses


@pytest.mark.slow
def test_03_drives_select_action_and_reads_the_pose(example_01):
    ckpt = example_01 / "train" / "checkpoints" / "last" / "pretrained_model"
    stdout = run_example("03_custom_loop.py", f"--checkpoint={ckpt}", "--task=door-open-v3", "--steps=12")
    lines = [line for line in stdout.splitlines() if line.startswith("step")]
    assert len(lines) >= 2 and all(" cm / " in line for line in lines)


@pytest.mark.slow
def test_04_pushes_with_the_results_on_the_card(example_01, tmp_path):
    ckpt = example_01 / "train" / "checkpoints" / "last" / "pretrained_model"
    captured_run(tmp_path, str(EXAMPLES / "04_push_to_hub.py"), [f"--checkpoint={ckpt}", "--repo_id=tester/ex",
                 f"--eval_info={example_01 / 'eval' / 'eval_info.json'}"])  # fmt: skip
    card = (tmp_path / "model" / "tester" / "ex" / "README.md").read_text()
    assert "| door-open-v3 | 1 |" in card
    assert any(c["call"] == "upload_folder" for c in hub_capture.calls(tmp_path))
