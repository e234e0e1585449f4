"""wandb logging (offline mode, no account): lerobot-train --wandb.enable=true logs the X- policies'
loss parts, ``train/loss_action`` and ``train/loss_pose``, next to the total, at every log step."""

from __future__ import annotations

import json
import os

import pytest
from commands import run_command, tiny_train_args
from tiny_dataset import make_tiny_dataset


def wandb_history(run_file) -> list[dict]:
    """The logged rows of an offline wandb run file (``run-<id>.wandb``), read with wandb's own reader."""
    from wandb.proto import wandb_internal_pb2
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(run_file))
    rows = []
    while (data := store.scan_data()) is not None:
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        if record.WhichOneof("record_type") == "history":
            rows.append(
                {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in record.history.item}
            )
    return rows


@pytest.mark.slow
def test_wandb_shows_the_action_and_pose_losses_separately(tmp_path):
    make_tiny_dataset(tmp_path / "ds", num_episodes=2, episode_length=20)
    args = [
        a
        for a in tiny_train_args(tmp_path / "ds", tmp_path / "out", "x_dp3", steps=3)
        if a != "--wandb.enable=false"
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = run_command([*args, "--wandb.enable=true", "--wandb.mode=offline", "--wandb.project=ximitator-test",
                           "--policy.interaction.pose_loss_weight=0.5"], env=env, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    (run_file,) = (tmp_path / "out" / "wandb").glob("offline-run-*/run-*.wandb")
    rows = [r for r in wandb_history(run_file) if "train/loss" in r]
    assert [r["train/steps"] for r in rows] == [1, 2, 3]
    for row in rows:
        # the parts are the parts of the logged total: L = L_action + lambda * L_pose
        assert row["train/loss"] == pytest.approx(
            row["train/loss_action"] + 0.5 * row["train/loss_pose"], rel=1e-5
        )
        assert row["train/loss_pose"] > 0
