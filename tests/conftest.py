"""Shared test setup: offline Hub, headless MuJoCo, and cheap env/recorder fixtures."""

from __future__ import annotations

import os

# Before anything imports huggingface_hub or mujoco.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

RECORDED_TASK = "pick-place-v3"
RECORDED_SEED = 3
RECORDED_EPISODES = 2


@pytest.fixture()
def two_torch_threads():
    """torch on two intra-op threads for the test, as on a 2-core machine by default.

    scripts/test.sh runs the suite in parallel workers with OMP_NUM_THREADS=1 (two torch pools on two
    cores run several times slower than their sum); the tests whose point is what happens across thread
    counts (the pose branch's worker, the frame cache's build) take back a second thread with this."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def recorded_dataset(tmp_path_factory: pytest.TempPathFactory):
    """A finished 2-episode pick-place-v3 recording (video images), shared by the recorder tests.

    Returns ``(RecordConfig, RecordSummary)``; the dataset lives at ``summary.root``.
    """
    from lerobot_ximitator.data.recorder import RecordConfig, RecordDatasetConfig, record

    root = Path(tmp_path_factory.mktemp("recording")) / "pick_place"
    cfg = RecordConfig(
        task=RECORDED_TASK,
        num_episodes=RECORDED_EPISODES,
        seed=RECORDED_SEED,
        progress=False,
        dataset=RecordDatasetConfig(repo_id="local/test_pick_place", root=str(root)),
    )
    return cfg, record(cfg)


@pytest.fixture()
def mw_builder():
    """Factory ``make(task, seed=0, **obs_kwargs) -> ObservationBuilder`` on a freshly reset env.

    Everything it builds is closed at teardown.
    """
    from lerobot_ximitator.envs.metaworld_sim import (
        ObservationBuilder,
        make_metaworld_env,
        reset_metaworld_env,
    )
    from lerobot_ximitator.observation.config import ObservationConfig

    made = []

    def make(task: str, seed: int = 0, **obs_kwargs):
        env = make_metaworld_env(task)
        reset_metaworld_env(env, seed)
        builder = ObservationBuilder(env, task, ObservationConfig(**obs_kwargs))
        made.append((env, builder))
        return builder

    yield make
    for env, builder in made:
        builder.close()
        env.close()


REACH_CAMERA_OBS = ["--obs.num_points=64", "--obs.image_height=64", "--obs.image_width=64",
                    "--obs.cameras=[corner2,gripperPOV]"]  # fmt: skip
"""Recorder flags of :func:`reach_cameras`: a 64-point cloud and two 64x64 cameras."""


@pytest.fixture(scope="session")
def reach_cameras(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 reach-v3 demos (``local/reach``) with both a point cloud and two video cameras: data every
    policy type trains on (the configs and multi-process tests)."""
    import sys

    from commands import run_command

    data = Path(tmp_path_factory.mktemp("reach_cameras")) / "reach"
    proc = run_command(
        [str(Path(sys.executable).parent / "lerobot-ximitator-record"), "--task=reach-v3", "--num_episodes=3",
         "--seed=0", "--dataset.repo_id=local/reach", f"--dataset.root={data}", "--dataset.image_mode=video",
         "--progress=false", *REACH_CAMERA_OBS],
        env={**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    return data


@pytest.fixture(scope="session")
def reach_points(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 reach-v3 demos (seed 0, ``local/reach``) with a 64-point cloud and no image: the data the
    x_dp3 / x_rise end-to-end, eval and Hub tests train on (read only: copy it to change it)."""
    from commands import BIN, REACH_POINTS_OBS, run

    data = Path(tmp_path_factory.mktemp("reach_points")) / "reach"
    run([str(BIN / "lerobot-ximitator-record"), "--task=reach-v3", "--num_episodes=2", "--seed=0",
         "--dataset.repo_id=local/reach", f"--dataset.root={data}", "--dataset.image_mode=none",
         "--progress=false", *REACH_POINTS_OBS])  # fmt: skip
    return data


LONGEST_FILES = ("test_reproduce.py", "test_faults.py", "test_sim_robot.py", "test_gpu_slice.py",
                 "test_edit_dataset.py", "test_lerobot_metaworld.py", "test_minari_converter.py")  # fmt: skip
"""The test files that took longest (1-5 min each) in the runs of benchmarks/results/test_suite_time.txt."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the longest files first. scripts/test.sh hands whole files to parallel workers in collection
    order, so a long file collected last runs alone at the end while the other workers idle."""
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(
        key=lambda item: rank.get(item.path.name, len(LONGEST_FILES))
    )  # stable: each file keeps its order
