"""A Minari Adroit dataset (D4RL demos) -> a LeRobotDataset like the recorder's (the library of
``lerobot-ximitator-convert-minari``, :mod:`lerobot_ximitator.cli.convert_minari`).

The standard Adroit demonstrations are D4RL's (``D4RL/door/expert-v2``, ``D4RL/door/human-v2``, ...,
distributed by Minari). They hold the env's own low-dimensional observations, not point clouds, so each
episode is replayed in the ``x_adroit`` eval env (:class:`~lerobot_ximitator.envs.x_robotics.XRoboticsEnv`)
and every frame is rendered there by the shared observation builder: the converted dataset has exactly
the recorder's features (``observation.point_cloud``, ``observation.state``, ``observation.object_pose``,
``action``, images) and sidecar, so ``lerobot-train`` and ``lerobot-eval --env.type=x_adroit`` use it as
they use a recording.

How an episode is replayed (``--replay``):

* ``state`` (for datasets that store ``env.get_env_state()`` in each step's ``infos["state"]``, as Farama's
  D4RL conversion scripts do): frame t is the simulator set to state t (``set_env_state``: qpos, qvel and
  the episode's object/goal placement, taken from its first state: mid-episode ``obj_pos`` of relocate
  is the ball's current position, which ``set_env_state`` would add to the ball's joint offsets again).
* ``actions``: start from the episode's first state (or, without states, reset with the episode's seed
  from Minari's episode metadata) and step the recorded actions.
* ``auto`` (default): ``state`` when the episodes have ``infos["state"]``, else ``actions``.

Either way the env's own observation after each recorded action is compared with the dataset's
(``--check_observations``): a dataset made with another version of the env, or one that cannot be
replayed, fails at the first frame that differs instead of giving wrong point clouds. Success is the
env's ``info["success"]`` after each recorded action; ``--success_only=true`` (default) keeps only the
episodes that reach it. The output is written atomically (:class:`~.writer.DatasetWriter`): an error
or Ctrl-C leaves the root as it was.

Getting the real datasets needs internet, once::

    pip install "minari[hdf5]"              # the package's [minari] extra
    minari download D4RL/door/expert-v2     # into ~/.minari/datasets (MINARI_DATASETS_PATH)
    lerobot-ximitator-convert-minari --dataset_id=D4RL/door/expert-v2 --num_episodes=25 \\
        --dataset.repo_id=local/adroit_door --dataset.root=data/adroit_door --dataset.image_mode=none
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.data.writer import (
    DatasetWriter,
    RecordDatasetConfig,
    dataset_features,
    dataset_frame,
    push_dataset,
    resolve_root,
)
from lerobot_ximitator.envs.families import env_family
from lerobot_ximitator.envs.robotics_tasks import ROBOTICS_TASKS, RoboticsTask, robotics_task
from lerobot_ximitator.envs.x_robotics_config import AdroitObservationConfig

REPLAY_MODES = ("auto", "state", "actions")
_PER_STEP_STATE = ("qpos", "qvel", "hand_qpos", "palm_pos")
"""Keys of an Adroit state dict that change every step; the others place objects/goals once per episode."""


@dataclass
class ConvertConfig:
    """Arguments of ``lerobot-ximitator-convert-minari``.

    Attributes:
        dataset_id: the Minari dataset (``D4RL/door/expert-v2``), already downloaded (``minari download``).
        task: the x_adroit task; None = the one whose env the dataset was made with (its env spec id).
        num_episodes: converted episodes to keep (the first ones that pass ``success_only``); None = all.
        success_only: keep only the episodes whose replay reaches the env's success.
        replay: ``auto``, ``state`` or ``actions`` (see the module docstring).
        check_observations: compare the env's observation with the dataset's at every frame.
        atol: absolute tolerance of that comparison (D4RL stores float32 observations).
        obs: observation settings (``--obs.*``, preset ``adroit``); evaluate with the same ``--env.obs.*``.
        dataset: output settings, as the recorder's (``--dataset.root``, ``--dataset.image_mode`` ...).
        overwrite: replace a non-empty ``--dataset.root``.
        push_to_hub, private: upload the converted dataset.
        progress: show a tqdm progress bar.
    """

    dataset_id: str = "D4RL/door/expert-v2"
    task: str | None = None
    num_episodes: int | None = None
    success_only: bool = True
    replay: str = "auto"
    check_observations: bool = True
    atol: float = 1e-4
    obs: AdroitObservationConfig = field(default_factory=AdroitObservationConfig)
    dataset: RecordDatasetConfig = field(
        default_factory=lambda: RecordDatasetConfig(repo_id="local/x_adroit")
    )
    overwrite: bool = False
    push_to_hub: bool = False
    private: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.replay not in REPLAY_MODES:
            raise ValueError(f"replay must be one of {list(REPLAY_MODES)}, got {self.replay!r}")
        if self.num_episodes is not None and self.num_episodes < 1:
            raise ValueError(f"num_episodes must be >= 1 or None, got {self.num_episodes}")
        if self.obs.env_family != "adroit":
            raise ValueError(f"--obs.state={self.obs.state} is not Adroit's: use --obs.preset=adroit")
        if self.dataset.image_mode not in ("video", "image", "none"):
            raise ValueError(
                f"dataset.image_mode must be video, image or none, got {self.dataset.image_mode!r}"
            )


@dataclass
class ConvertSummary:
    """What a conversion produced."""

    root: Path
    task: str
    replay: str
    kept: int
    rejected: int
    frames: int
    wall_s: float

    def format(self) -> str:
        rate = self.frames / self.wall_s if self.wall_s > 0 else 0.0
        return (
            f"Conversion summary ({self.task}, replay={self.replay}):\n"
            f"  kept {self.kept} episodes, rejected {self.rejected} (no success), {self.frames} frames in "
            f"{self.wall_s:.1f} s ({rate:.1f} frames/s)\n  dataset: {self.root}"
        )


def load_minari_dataset(dataset_id: str) -> Any:
    """``minari.load_dataset(dataset_id)`` with errors that say how to get Minari or the dataset."""
    try:
        import minari
    except ImportError as e:
        raise RuntimeError(
            'Minari is not installed: pip install "lerobot_policy_ximitator[minari]" (or "minari[hdf5]")'
        ) from e
    try:
        return minari.load_dataset(dataset_id)
    except FileNotFoundError as e:
        raise FileNotFoundError(
            f"Minari dataset {dataset_id!r} is not on this machine ({e}). Download it once, online: "
            f"`minari download {dataset_id}` (datasets go to MINARI_DATASETS_PATH, default ~/.minari/datasets)."
        ) from e


def task_of_dataset(dataset: Any) -> RoboticsTask:
    """The x_adroit task whose gymnasium env made ``dataset`` (ValueError for any other env)."""
    env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    for task in ROBOTICS_TASKS["adroit"].values():
        if task.env_id == env_id:
            return task
    raise ValueError(
        f"Minari dataset {dataset.spec.dataset_id!r} was made with env {env_id!r}, not an Adroit one "
        f"({[t.env_id for t in ROBOTICS_TASKS['adroit'].values()]}); pass --task to force one."
    )


def _state_at(states: dict[str, np.ndarray], t: int) -> dict[str, np.ndarray]:
    """The state dict of step ``t``: per-step keys at t, the episode's placement keys at 0."""
    return {k: np.asarray(v[t] if k in _PER_STEP_STATE else v[0]) for k, v in states.items()}


def _check(expected: np.ndarray, got: np.ndarray, atol: float, episode: int, t: int, how: str) -> None:
    diff = float(np.max(np.abs(np.asarray(expected, np.float64) - np.asarray(got, np.float64))))
    if not np.isfinite(diff) or diff > atol:
        raise RuntimeError(
            f"Episode {episode}, frame {t}: the replayed env's observation differs from the dataset's by "
            f"{diff:.3g} (> atol {atol}) after {how}. The dataset was made with another version of the env, "
            "or cannot be replayed this way: try --replay=state / --replay=actions, or, if the difference "
            "is only precision, a larger --atol (--check_observations=false skips the check)."
        )


def replay_episode(env: Any, episode: Any, seed: int | None, cfg: ConvertConfig, mode: str, with_image: bool):
    """Replay one Minari episode in ``env`` (an :class:`XRoboticsEnv`); returns ``(success, frames)``.

    The check compares the env's own observation after each recorded action with the dataset's next one:
    in ``state`` mode one step from the restored state t (so it tests that the states, actions and this
    env's dynamics agree), in ``actions`` mode along the whole replay (so it also catches drift). Not at
    the restored state itself: MuJoCo envs read site positions that lag qpos by one integration step, so
    an observation is not a function of the state it is stored with (the first one, made by a reset, is:
    it is checked too).
    """
    actions = np.asarray(episode.actions, dtype=np.float32)
    observations = np.asarray(episode.observations)
    if actions.ndim != 2 or actions.shape[1] != env.action_space.shape[0]:
        raise ValueError(
            f"Episode {episode.id}: actions of shape {actions.shape}, but {env.task} takes {env.action_space.shape[0]}"
        )
    if not np.all(np.isfinite(actions)):
        raise ValueError(f"Episode {episode.id}: its actions contain NaN or inf")
    actions = np.clip(actions, -1.0, 1.0)
    states = episode.infos.get("state") if isinstance(episode.infos, dict) else None
    frames: list[dict] = []
    success = False
    key = env.spec_entry.success_key
    if states is None and seed is None:
        raise ValueError(
            f"Episode {episode.id} has neither infos['state'] nor a reset seed in its Minari metadata: "
            "it cannot be replayed from its start."
        )
    env.reset(seed=None if seed is None else int(seed))  # makes the simulator; with a seed, the start
    if states is not None:
        env.sim.set_env_state(_state_at(states, 0))
    if cfg.check_observations:
        how = "restoring its first state" if states is not None else f"reset(seed={seed})"
        _check(observations[0], env.raw_obs_now(), cfg.atol, episode.id, 0, how)
    for t in range(len(actions)):
        if mode == "state" and t > 0:
            env.sim.set_env_state(_state_at(states, t))
        obs = env.observe()
        frames.append(dataset_frame(obs, env.object_pose, actions[t], env.task_description, with_image))
        _, _, _, _, info = env.sim.step(actions[t])
        success = success or bool(info.get(key, False))
        if cfg.check_observations:
            how = "one recorded action from the restored state" if mode == "state" else "the recorded actions"
            _check(observations[t + 1], env.raw_obs_now(), cfg.atol, episode.id, t + 1, how)
    return success, frames


def convert(cfg: ConvertConfig) -> ConvertSummary:
    """Convert ``cfg.dataset_id`` into a LeRobotDataset at ``cfg.dataset.root`` (see the module docstring)."""
    from tqdm import tqdm

    data = load_minari_dataset(cfg.dataset_id)
    task = robotics_task("adroit", cfg.task) if cfg.task else task_of_dataset(data)
    episodes = list(data.episode_indices)
    if not episodes:
        raise ValueError(f"Minari dataset {cfg.dataset_id!r} has no episodes")
    first = next(data.iterate_episodes([episodes[0]]))
    has_state = isinstance(first.infos, dict) and isinstance(first.infos.get("state"), dict)
    mode = ("state" if has_state else "actions") if cfg.replay == "auto" else cfg.replay
    if mode == "state" and not has_state:
        raise ValueError(f"--replay=state, but the episodes of {cfg.dataset_id!r} have no infos['state']")
    seeds = {int(m["id"]): m.get("seed") for m in data.storage.get_episode_metadata(episodes)}

    family = env_family("adroit")
    with_image = cfg.dataset.image_mode != "none"
    features = dataset_features(cfg.obs, cfg.dataset.image_mode, task.num_targets, task.action_names)
    root = resolve_root(cfg.dataset)
    env = family.make_env(task.name, cfg.obs, None)
    kept, rejected = 0, 0
    converted: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    target = cfg.num_episodes or len(episodes)
    writer = DatasetWriter(root, cfg.dataset, family.fps, features, family.robot_type, cfg.overwrite)
    try:
        with writer:
            bar = tqdm(total=target, desc="episodes", unit="ep", disable=not cfg.progress)
            for episode in data.iterate_episodes(episodes):
                if kept >= target:
                    break
                ok, frames = replay_episode(env, episode, seeds.get(int(episode.id)), cfg, mode, with_image)
                if cfg.success_only and not ok:
                    rejected += 1
                    bar.set_postfix(rejected=rejected)
                    continue
                index = writer.add_episode(frames)
                converted.append(
                    {
                        "episode_index": index,
                        "minari_episode": int(episode.id),
                        "frames": len(frames),
                        "success": ok,
                    }
                )
                kept += 1
                bar.update(1)
                bar.set_postfix(
                    rejected=rejected, fps=f"{writer.frames / (time.perf_counter() - t_start):.0f}"
                )
            bar.close()
            if kept == 0:
                raise RuntimeError(
                    f"No episode of {cfg.dataset_id!r} reached success in replay ({rejected} tried): nothing "
                    "was written. Pass --success_only=false to keep them anyway."
                )
            writer.commit(
                {
                    "env_type": family.env_type,
                    "fps": family.fps,
                    "tasks": [task.name],
                    "targets": {task.name: [str(s) for s in task.targets]},
                    "obs": cfg.obs.to_dict(),
                    "obs_preset": cfg.obs.preset,
                    "source": {
                        "minari_dataset": cfg.dataset_id,
                        "replay": mode,
                        "success_only": cfg.success_only,
                    },
                    "kept": {task.name: kept},
                    "rejected": {task.name: rejected},
                    # Per episode_index: the Minari episode it was converted from.
                    "episodes": converted,
                }
            )
    finally:
        env.close()
    summary = ConvertSummary(
        root, task.name, mode, kept, rejected, writer.frames, time.perf_counter() - t_start
    )
    if cfg.push_to_hub:
        push_dataset(cfg.dataset.repo_id, root, private=cfg.private)
    return summary
