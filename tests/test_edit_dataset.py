"""Our datasets are standard LeRobot datasets: every ``lerobot-edit-dataset`` operation works on them,
the result trains with stock ``lerobot-train``, and what the policies need travels with the edit.

Each operation runs through LeRobot's own CLI entry point (all in one process; the refused merge as the
``lerobot-edit-dataset`` command itself) on tiny recordings made by ``lerobot-ximitator-record``
(a 64-point cloud and two video cameras; one with PNG images for ``convert_image_to_video``; an RGB-D
one for the depth path). After every edit, ``meta/info.json`` still holds the recording's observation
settings (``features["observation.state"]["info"]["ximitator"]``) and a policy trained on the result
saves them in its config, which is what the settings check compares at evaluation.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from commands import LEROBOT_TRAIN_MODULE, run_command, run_in_one_process

from lerobot_ximitator.features import CALIBRATION_FILE, DATASET_INFO_FEATURE, DATASET_INFO_KEY, POINT_CLOUD
from lerobot_ximitator.observation.settings import read_dataset_observation_settings

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
OBS = ["--obs.num_points=64", "--obs.image_height=64", "--obs.image_width=64"]
TRAIN_ARGS = ["--policy.type=x_dp3", "--steps=2", "--batch_size=4", "--save_freq=2", "--log_freq=1",
              "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
              "--policy.action_head.down_dims=[32,64]", "--policy.action_head.num_inference_steps=2",
              "--policy.interaction.n_cond_steps=4"]  # fmt: skip


def run(args: list[str], ok: bool = True) -> subprocess.CompletedProcess:
    proc = run_command([str(a) for a in args], env=ENV, capture_output=True, text=True, timeout=900)
    if ok:
        assert proc.returncode == 0, (
            f"{args[0]} {args[1:4]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


def record(root: Path, repo_id: str, episodes: int, *extra: str) -> Path:
    run([BIN / "lerobot-ximitator-record", "--task=reach-v3", f"--num_episodes={episodes}", "--seed=0",
         f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", "--progress=false", *OBS, *extra])  # fmt: skip
    return root


def info_json(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


def carried(root: Path) -> dict:
    return info_json(root)["features"][DATASET_INFO_FEATURE]["info"][DATASET_INFO_KEY]


def in_place_copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


EDIT_MODULE = "lerobot.scripts.lerobot_edit_dataset"
"""What the lerobot-edit-dataset command runs: the fixture runs every edit through it in one process."""


def edit_args(
    repo_id: str, root: Path, operation: str, *args: str, new: tuple[str, Path] | None = None
) -> list:
    """lerobot-edit-dataset's arguments for ``operation`` on ``root``; in place (LeRobot keeps a backup)
    unless ``new`` is given."""
    new_repo_id, new_root = new or (repo_id, root)
    return [f"--repo_id={repo_id}", f"--root={root}", f"--new_repo_id={new_repo_id}", f"--new_root={new_root}",
            f"--operation.type={operation}", *args]  # fmt: skip


@pytest.fixture(scope="module")
def edited(tmp_path_factory) -> dict:
    """The recordings, and every lerobot-edit-dataset operation applied to them: ``{name: root}``.

    The edits run one after another through LeRobot's own entry point in one process (tests/one_process.py):
    each is the stock command, and the suite pays LeRobot's imports once instead of eleven times."""
    tmp = tmp_path_factory.mktemp("edit")
    src = record(
        tmp / "src", "local/src", 3, "--dataset.image_mode=video", "--obs.cameras=[corner2,gripperPOV]"
    )
    png = record(tmp / "png", "local/png", 2, "--dataset.image_mode=image", "--obs.cameras=[corner2]")
    # RGB-D: edit the depth recording, then make its clouds; meta/calibration.json does not survive the
    # edit, the calibration in meta/info.json does
    rgbd = record(tmp / "rgbd", "local/rgbd", 2, "--obs.depth=true")
    # A dataset made elsewhere, given poses with add_object_pose, then edited
    from tiny_dataset import make_tiny_dataset

    from lerobot_ximitator.data.object_pose import add_object_pose

    plain = make_tiny_dataset(tmp / "plain", num_episodes=3, episode_length=12, with_pose=False)
    poses = make_tiny_dataset(tmp / "plain_ref", num_episodes=3, episode_length=12).hf_dataset.with_format(
        "numpy"
    )
    add_object_pose(plain, poses["observation.object_pose"], output_dir=tmp / "posed", repo_id="local/tiny")
    in_place = {name: in_place_copy(src, tmp / name) for name in ("tasks", "stats", "reencoded")}

    out = {"source": src}
    new = {
        name: (f"local/{name}", tmp / name)
        for name in ("del", "split", "removed", "video", "rgbd1", "posed_del")
    }
    # fmt: off
    edits = {  # name: (arguments, the edited dataset's root)
        "delete_episodes": (edit_args("local/src", src, "delete_episodes", "--operation.episode_indices=[1]",
                                      new=new["del"]), tmp / "del"),
        "split": (edit_args("local/src", src, "split", '--operation.splits={"train": 0.67, "val": 0.33}',
                            new=new["split"]), tmp / "split" / "train"),
        "merge": (["--repo_id=local/merged", "--new_repo_id=local/merged", f"--new_root={tmp / 'merged'}",
                   "--operation.type=merge", "--operation.repo_ids=[local/src,local/del]",
                   f"--operation.roots=[{src},{tmp / 'del'}]"], tmp / "merged"),
        "remove_feature": (edit_args("local/src", src, "remove_feature",
                                     "--operation.feature_names=[observation.images.gripperPOV]",
                                     new=new["removed"]), tmp / "removed"),
        "modify_tasks": (edit_args("local/src", in_place["tasks"], "modify_tasks",
                                   "--operation.new_task=reach the red goal"), in_place["tasks"]),
        "convert_image_to_video": (edit_args("local/png", png, "convert_image_to_video",
                                             "--operation.num_workers=1", new=new["video"]), tmp / "video"),
        "recompute_stats": (edit_args("local/src", in_place["stats"], "recompute_stats",
                                      "--operation.overwrite=true"), in_place["stats"]),
        "reencode_videos": (edit_args("local/src", in_place["reencoded"], "reencode_videos",
                                      "--operation.overwrite=true"), in_place["reencoded"]),
        "info": (edit_args("local/src", src, "info", "--operation.show_features=true"), None),
        "rgbd": (edit_args("local/rgbd", rgbd, "delete_episodes", "--operation.episode_indices=[0]",
                           new=new["rgbd1"]), tmp / "rgbd1"),
        "add_object_pose": (edit_args("local/tiny", tmp / "posed", "delete_episodes",
                                      "--operation.episode_indices=[2]", new=new["posed_del"]), tmp / "posed_del"),
    }
    # fmt: on
    outputs = run_in_one_process(EDIT_MODULE, [args for args, _ in edits.values()])
    assert len(outputs) == len(edits)  # every edit ran
    out.update({name: root for name, (_, root) in edits.items() if root is not None})
    out["info"] = outputs[list(edits).index("info")]

    assert not (tmp / "rgbd1" / CALIBRATION_FILE).exists()
    run([BIN / "lerobot-ximitator-depth-to-cloud", "--repo_id=local/rgbd1", f"--root={tmp / 'rgbd1'}",
         "--output.repo_id=local/depth_cloud", f"--output.root={tmp / 'depth_cloud'}", "--progress=false"])  # fmt: skip
    out["depth_to_cloud"] = tmp / "depth_cloud"
    out["tmp"] = tmp
    return out


@pytest.fixture(scope="module")
def trained(edited) -> Path:
    """Two stock lerobot-train steps of x_dp3 on each edited dataset, all through lerobot-train's own entry
    point in one process: checkpoints under ``<i>/``."""
    out = edited["tmp"] / "train"
    calls = [[f"--dataset.repo_id=local/{name}", f"--dataset.root={edited[name]}", f"--output_dir={out / str(i)}",
              *TRAIN_ARGS, *TRAIN_EXTRA.get(name, [])] for i, name in enumerate(TRAINED)]  # fmt: skip
    assert len(run_in_one_process(LEROBOT_TRAIN_MODULE, calls)) == len(TRAINED)
    return out


def checkpoint(trained: Path, name: str) -> Path:
    return trained / str(TRAINED.index(name)) / "checkpoints" / "last" / "pretrained_model"


OPERATIONS = ["delete_episodes", "split", "merge", "remove_feature", "modify_tasks", "convert_image_to_video",
              "recompute_stats", "reencode_videos"]  # fmt: skip
TRAINED = [*OPERATIONS, "depth_to_cloud", "add_object_pose"]
TRAIN_EXTRA = {"convert_image_to_video": ["--dataset.use_imagenet_stats=false"]}
"""LeRobot's convert_image_to_video drops the converted cameras' stats, and lerobot-train's default
``use_imagenet_stats=true`` then fails on the missing key, for any dataset (docs/upstream.md); x_dp3
does not read the images, so it trains without their stats."""
EPISODES = {"delete_episodes": 2, "split": 2, "merge": 5, "remove_feature": 3, "modify_tasks": 3,
            "convert_image_to_video": 2, "recompute_stats": 3, "reencode_videos": 3}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("operation", OPERATIONS)
def test_each_edit_keeps_the_cloud_and_the_recording_settings(edited, operation):
    root = edited[operation]
    info = info_json(root)
    assert info["total_episodes"] == EPISODES[operation]
    assert info["features"][POINT_CLOUD]["shape"] == [64 * 3]  # stored flat
    source = edited["source"] if operation != "convert_image_to_video" else edited["tmp"] / "png"
    assert carried(root) == carried(source) and carried(root)["obs"]["num_points"] == 64
    # what a policy adopts: the same settings as the recording's, no sidecar file needed
    assert read_dataset_observation_settings(info["features"]) == read_dataset_observation_settings(
        None, source
    )
    if operation == "modify_tasks":
        tasks = (root / "meta" / "tasks.parquet").read_bytes()
        assert b"reach the red goal" in tasks
    if operation == "convert_image_to_video":
        assert info["features"]["observation.images.corner2"]["dtype"] == "video"
    if operation == "remove_feature":
        assert "observation.images.gripperPOV" not in info["features"]


@pytest.mark.slow
def test_info_lists_the_point_cloud(edited):
    assert POINT_CLOUD in edited["info"]


@pytest.mark.slow
def test_every_edited_dataset_trains_with_lerobot_train_and_keeps_the_settings(edited, trained):
    """The checkpoint of each edit's result saves the recording's settings (what evaluation checks)."""
    expected = read_dataset_observation_settings(None, edited["source"])
    for op in OPERATIONS:
        config = json.loads((checkpoint(trained, op) / "config.json").read_text())
        assert config["input_features"][POINT_CLOUD]["shape"] == [64, 3], op
        settings = config["observation_settings"]
        if op == "convert_image_to_video":  # that recording has one camera, the others two
            assert settings["cameras"] == ["corner2"], op
            settings = {**settings, "cameras": expected["cameras"]}
        assert settings == expected, op


@pytest.mark.slow
def test_an_edited_rgbd_recording_still_makes_its_clouds_and_trains(edited, trained):
    root = edited["depth_to_cloud"]
    assert info_json(root)["total_episodes"] == 1
    depth_cloud = carried(root)["depth_cloud"]
    assert (
        depth_cloud["calibration"]["cameras"]["corner2"]
        == carried(edited["tmp"] / "rgbd")["calibration"]["cameras"]["corner2"]
    )
    config = json.loads((checkpoint(trained, "depth_to_cloud") / "config.json").read_text())
    assert config["depth_cloud"] == depth_cloud and config["input_features"][POINT_CLOUD]["shape"] == [64, 3]


@pytest.mark.slow
def test_a_dataset_given_poses_then_edited_trains(edited, trained):
    assert info_json(edited["add_object_pose"])["total_episodes"] == 2
    config = json.loads((checkpoint(trained, "add_object_pose") / "config.json").read_text())
    assert config["input_features"][POINT_CLOUD]["shape"] == [64, 3]


@pytest.mark.slow
def test_the_policy_trained_on_a_merge_evaluates_and_its_settings_check_still_bites(edited, trained):
    env = ["--env.type=x_metaworld", "--env.task=reach-v3", "--env.episode_length=10", *[f"--env.{a[2:]}" for a in OBS],
           "--env.obs.cameras=[corner2,gripperPOV]"]  # fmt: skip
    common = [BIN / "lerobot-eval", f"--policy.path={checkpoint(trained, 'merge')}", "--eval.n_episodes=1",
              "--eval.batch_size=1", "--policy.device=cpu"]  # fmt: skip
    run([*common, *env, f"--output_dir={edited['tmp'] / 'eval'}"])
    wrong = run(
        [*common, *env, "--env.obs.crop_max=[0.5,1.0,0.6]", f"--output_dir={edited['tmp'] / 'eval2'}"],
        ok=False,
    )
    assert wrong.returncode != 0 and "crop_max: trained with" in wrong.stdout + wrong.stderr


@pytest.mark.slow
def test_a_merge_of_recordings_made_with_different_settings_is_refused(edited):
    """LeRobot's merge compares features; ours carry the settings, so a different crop is refused."""
    other = in_place_copy(edited["source"], edited["tmp"] / "other_crop")
    info = info_json(other)
    info["features"][DATASET_INFO_FEATURE]["info"][DATASET_INFO_KEY]["obs"]["crop_max"] = [0.5, 1.0, 0.6]
    (other / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    proc = run([BIN / "lerobot-edit-dataset", "--repo_id=local/m2", "--new_repo_id=local/m2",
                f"--new_root={edited['tmp'] / 'm2'}", "--operation.type=merge",
                "--operation.repo_ids=[local/src,local/other]", f"--operation.roots=[{edited['source']},{other}]"],
               ok=False)  # fmt: skip
    message = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "Same features is expected" in message
    # LeRobot's message shows both feature sets: the differing crop is in it, both values
    assert "'crop_max': [0.5, 1.0, 0.6]" in message and "'crop_max': [0.55, 1.05, 0.6]" in message
    assert not (edited["tmp"] / "m2" / "meta" / "info.json").exists()
