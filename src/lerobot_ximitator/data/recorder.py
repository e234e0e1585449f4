"""Recording scripted-expert demos (MetaWorld, Fetch, Adroit door) as a LeRobotDataset v3 (the library of
``lerobot-ximitator-record``, :mod:`lerobot_ximitator.cli.record`).

Every frame goes through the same env and observation builder as ``--env.type=x_metaworld`` (or, with
``--env=fetch`` / ``--env=adroit``, ``--env.type=x_fetch`` / ``x_adroit``; :mod:`lerobot_ximitator.envs.families`), so a policy trained on
the recording sees the same point clouds, images and states at evaluation time. Features:

* ``observation.point_cloud``  float32 (P, 3) xyz or (P, 6) xyz+rgb, world frame
* ``observation.state``        float32 (D,)  (``--obs.state``: 9-d tcp_fingers / hand_fingers, 4-d hand_gripper;
  Fetch: 5-d fetch_gripper; Adroit: 24-d adroit_hand)
* ``observation.image``        video/image (H, W, 3)  (``--dataset.image_mode=video|image|none``); with
  ``--obs.cameras=[corner2,gripperPOV]`` instead one ``observation.images.<camera>`` per listed camera
* ``observation.object_pose``  float32 (9n,) ground-truth target poses, names from ``pose_feature_names``
* ``action``                   float32 (A,)  the (clipped) command sent at this frame (MetaWorld, Fetch: 4; Adroit door: 28)
* ``task``                     the task's language description

``observation.*[t]`` is the state before ``action[t]`` is applied. Only successful episodes are kept
(the env's success at any step); an episode stops ``--steps_after_success`` steps after its
first success or at the step cap. Attempt ``k`` of a task is reset with seed ``--seed + k`` (attempts
that fail consume their seed), so a recording is a function of its arguments; the sidecar
``meta/ximitator.json`` lists, per kept ``episode_index``, its task and reset seed (``"episodes"``).

The dataset is written atomically (:class:`~.writer.DatasetWriter`): an interrupted recording leaves
either the old or the new dataset at ``--dataset.root``, never a half-written one.

Example::

    lerobot-ximitator-record --task=assembly-v3 --num_episodes=10 --seed=0 \\
        --dataset.repo_id=local/mw_assembly --dataset.root=data/mw_assembly
    lerobot-ximitator-record --task=reach-v3 --obs.preset=dp3 ...   # DP3's camera, crop and state
    lerobot-ximitator-record --task=reach-v3 --obs.cameras='[corner2,gripperPOV]' ...  # two RGB views
    lerobot-ximitator-record --env=fetch --task=push ...   # Fetch's scripted expert, preset fetch
    lerobot-ximitator-record --env=adroit --task=door ...  # the Adroit door expert, preset adroit
    lerobot-ximitator-record --env=lerobot_metaworld --task=push-v3 ...  # LeRobot's --env.type=metaworld
    lerobot-ximitator-record --env=lerobot_aloha --task=AlohaInsertion-v0 ...  # LeRobot's --env.type=aloha

Adroit hammer, pen and relocate have no scripted expert here: their demos (and D4RL's door demos) come
from ``lerobot-ximitator-convert-minari``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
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
from lerobot_ximitator.envs.stickers import StickerConfig, StickerPainter
from lerobot_ximitator.envs.x_robotics_config import AdroitObservationConfig, FetchObservationConfig
from lerobot_ximitator.features import CALIBRATION_FILE, MARKERS_FILE, OBJECTS_FILE
from lerobot_ximitator.observation.config import ObservationConfig


@dataclass
class RecordConfig:
    """Arguments of ``lerobot-ximitator-record`` (draccus: ``--task=... --dataset.root=...``).

    Attributes:
        env: the env family, ``metaworld`` (default), ``fetch`` or ``adroit`` (``--env=fetch``: the
            defaults are :class:`FetchRecordConfig`'s; ``--env=adroit``: :class:`AdroitRecordConfig`'s,
            task ``door`` only, the other Adroit tasks' demos come from ``lerobot-ximitator-convert-minari``;
            ``--env=lerobot_metaworld``: MetaWorld through LeRobot's own ``--env.type=metaworld``, with exactly
            its features (480x480 ``corner2`` image, 4-d state) plus the poses, for x_act / act;
            ``--env=lerobot_aloha``: LeRobot's ``--env.type=aloha``, the same way (480x640 ``top``, 14-d).
        task: MetaWorld: a v3 task, a difficulty group (``hard``...) or a comma-separated list; Fetch:
            ``push``, ``pick_and_place`` or both. All tasks of one dataset must have the same number of
            target objects (``observation.object_pose`` size).
        num_episodes: successful episodes to keep per task.
        seed: seed of the first attempt of each task; attempt k uses ``seed + k``.
        max_attempts: attempts per task before giving up (default ``3 * num_episodes``).
        episode_length: step cap per attempt; None = the task's default (same as the eval env's).
        steps_after_success: frames still recorded after the first successful step.
        obs: observation settings (``--obs.preset=default|dp3|dp3_exact`` plus single-field overrides such
            as ``--obs.num_points=1024`` or ``--obs.cameras='[corner2,gripperPOV]'``); evaluate with the
            same ``--env.obs.*``. The sidecar stores the resolved values (``"obs"``, ``cameras`` included)
            and the preset name (``"obs_preset"``).
        dataset: output settings.
        push_to_hub: upload after a successful local write.
        private: create the Hub repo private.
        overwrite: replace a non-empty ``--dataset.root``.
        progress: show a tqdm progress bar.
        sticker: glue an ArUco marker on each target object, drawn into the depth camera's images, and
            write ``meta/markers.json`` and the objects' meshes (for measuring ``lerobot-ximitator-label-poses``
            against the true poses; :mod:`lerobot_ximitator.envs.stickers`). Needs ``--obs.depth=true``.
    """

    env: str = "metaworld"
    task: str = "assembly-v3"
    num_episodes: int = 10
    seed: int = 0
    max_attempts: int | None = None
    episode_length: int | None = None
    steps_after_success: int = 5
    obs: ObservationConfig = field(default_factory=ObservationConfig)
    dataset: RecordDatasetConfig = field(default_factory=RecordDatasetConfig)
    push_to_hub: bool = False
    private: bool = False
    overwrite: bool = False
    progress: bool = True
    sticker: StickerConfig = field(default_factory=StickerConfig)

    def __post_init__(self) -> None:
        family = env_family(self.env)  # raises for an unknown env
        if family.obs_family is None:  # one of LeRobot's env types: its features, not --obs.*
            if self.obs != ObservationConfig() or self.sticker.enabled:
                raise ValueError(
                    f"--env={self.env} records LeRobot's own --env.type={family.env_type} features exactly "
                    "(its camera and state); --obs.* and --sticker.* do not apply to it: drop them"
                )
            return self._check_counts()
        if self.sticker.enabled and not self.obs.depth:
            raise ValueError(
                "--sticker.enabled=true draws markers for the depth camera: add --obs.depth=true"
            )
        if self.obs.env_family != family.obs_family:
            raise ValueError(
                f"The observation settings are for {self.obs.env_family} (state {self.obs.state!r}), but "
                f"--env={self.env}: use --obs.preset={self.env if self.env != 'metaworld' else 'default'}."
            )
        self._check_counts()

    def _check_counts(self) -> None:
        if self.num_episodes < 1:
            raise ValueError(f"num_episodes must be >= 1, got {self.num_episodes}")
        if self.max_attempts is not None and self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")
        if self.steps_after_success < 0:
            raise ValueError(f"steps_after_success must be >= 0, got {self.steps_after_success}")
        if self.dataset.image_mode not in ("video", "image", "none"):
            raise ValueError(
                f"dataset.image_mode must be video, image or none, got {self.dataset.image_mode!r}"
            )

    @property
    def tasks(self) -> list[str]:
        """The expanded list of tasks (raises ValueError for unsupported names)."""
        return env_family(self.env).tasks(self.task)

    @property
    def attempts_per_task(self) -> int:
        """Maximum number of attempts per task."""
        return self.max_attempts if self.max_attempts is not None else 3 * self.num_episodes


@dataclass
class FetchRecordConfig(RecordConfig):
    """:class:`RecordConfig` of ``--env=fetch``: task ``push`` and the ``fetch`` observation preset by default."""

    env: str = "fetch"
    task: str = "push"
    obs: FetchObservationConfig = field(default_factory=FetchObservationConfig)


@dataclass
class AdroitRecordConfig(RecordConfig):
    """:class:`RecordConfig` of ``--env=adroit``: task ``door`` (the only one with a scripted expert) and the
    ``adroit`` observation preset by default."""

    env: str = "adroit"
    task: str = "door"
    obs: AdroitObservationConfig = field(default_factory=AdroitObservationConfig)


@dataclass
class LeRobotMetaWorldRecordConfig(RecordConfig):
    """:class:`RecordConfig` of ``--env=lerobot_metaworld``: LeRobot's own ``metaworld`` env type, recorded
    with exactly its features (:mod:`lerobot_ximitator.envs.lerobot_metaworld`); task ``push-v3`` by default."""

    env: str = "lerobot_metaworld"
    task: str = "push-v3"


@dataclass
class LeRobotAlohaRecordConfig(RecordConfig):
    """:class:`RecordConfig` of ``--env=lerobot_aloha``: LeRobot's own ``aloha`` env type (gym-aloha), with
    exactly its features (:mod:`lerobot_ximitator.envs.lerobot_aloha`); task ``AlohaTransferCube-v0`` by
    default (or ``AlohaInsertion-v0``), the scripted experts of :mod:`lerobot_ximitator.envs.aloha_expert`."""

    env: str = "lerobot_aloha"
    task: str = "AlohaTransferCube-v0"


RECORD_CONFIGS: dict[str, type[RecordConfig]] = {
    "metaworld": RecordConfig,
    "lerobot_metaworld": LeRobotMetaWorldRecordConfig,
    "lerobot_aloha": LeRobotAlohaRecordConfig,
    "fetch": FetchRecordConfig,
    "adroit": AdroitRecordConfig,
}
"""The config class of each ``--env`` the recorder records (its defaults are that env's)."""


@dataclass
class RecordSummary:
    """What a recording produced (``recovered``: what :func:`recover_interrupted_install` did first)."""

    root: Path
    kept: dict[str, int]
    rejected: dict[str, int]
    frames: int
    wall_s: float
    pushed: bool = False
    recovered: list[str] = field(default_factory=list)

    @property
    def frames_per_s(self) -> float:
        """Kept frames per wall-clock second (simulation, rendering, rejected attempts, encoding, finalize)."""
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def format(self) -> str:
        """Human-readable summary."""
        lines = ["Recording summary:"]
        for task in self.kept:
            lines.append(f"  {task}: kept {self.kept[task]} episodes, rejected {self.rejected[task]}")
        lines.append(
            f"  total: kept {sum(self.kept.values())}, rejected {sum(self.rejected.values())}, "
            f"{self.frames} frames in {self.wall_s:.1f} s ({self.frames_per_s:.1f} frames/s)"
        )
        lines.append(f"  dataset: {self.root}" + (" (pushed to the Hub)" if self.pushed else ""))
        return "\n".join(lines)


def run_expert_episode(
    env: Any,
    policy: Any,
    seed: int,
    steps_after_success: int,
    with_image: bool = True,
    paint: Callable[[Any, dict, dict], dict] | None = None,
    clip: bool = True,
) -> tuple[bool, list[dict]]:
    """One scripted-expert attempt in an eval env (``terminate_on_success=False``), any family.

    Returns ``(success, frames)``; each frame holds the observation before its action, the action
    actually sent (float32 (A,), clipped to [-1, 1] unless ``clip=False``: the family's
    ``clips_actions``), the object pose, and the task description.
    ``paint(env, obs, info)`` returns the observation as it is written (the stickers); the policy
    acts on the raw state either way.
    """
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()  # experts with a phase (Fetch pick-and-place, Adroit door) start over
    if hasattr(policy, "attach"):
        policy.attach(env.sim)  # experts that steer with the simulator's own model (Adroit door)
    frames: list[dict] = []
    success_at: int | None = None
    cap = env._max_episode_steps
    for t in range(cap):
        action = np.asarray(policy.get_action(env.raw_obs), dtype=np.float32)
        if clip:
            action = np.clip(action, -1.0, 1.0)
        written = paint(env, obs, info) if paint is not None else obs
        frames.append(dataset_frame(written, info["object_pose"], action, env.task_description, with_image))
        obs, _, _, truncated, info = env.step(action)
        if success_at is None and info["is_success"]:
            success_at = t
        if success_at is not None and t - success_at >= steps_after_success:
            break
        if truncated:
            break
    return success_at is not None, frames


def record(cfg: RecordConfig) -> RecordSummary:
    """Record ``cfg.num_episodes`` successful expert episodes per task into ``--dataset.root``.

    First undoes what an earlier, killed recording into the same root left (:func:`recover_interrupted_install`,
    printed and returned in ``RecordSummary.recovered``). Raises FileExistsError before recording if the
    root is occupied (and not ``--overwrite``), ValueError for unsupported tasks, mixed object counts or
    an env without an expert, RuntimeError if no episode succeeded or a requested push fails (the local
    dataset is then kept). If recording fails or is interrupted, the root keeps what it had (nothing, or
    the previous dataset) and no temporary folder remains (:class:`DatasetWriter`).
    """
    from tqdm import tqdm

    family = env_family(cfg.env)
    tasks = cfg.tasks
    counts = {t: len(family.targets(t)) for t in tasks}
    if len(set(counts.values())) > 1:
        raise ValueError(
            "All tasks of one dataset must have the same number of target objects (observation.object_pose "
            f"has a fixed size); got {counts}. Record them into separate datasets."
        )
    actions = {t: family.action_names(t) for t in tasks}
    if len({tuple(a) for a in actions.values()}) > 1:
        raise ValueError(f"All tasks of one dataset must have the same actions; got {actions}")
    experts = {t: family.make_expert(t) for t in tasks}  # before any file is touched: raises if none
    n_objects = next(iter(counts.values()))
    root = resolve_root(cfg.dataset)
    with_image = cfg.dataset.image_mode != "none"
    episodes: list[dict[str, Any]] = []
    kept = dict.fromkeys(tasks, 0)
    rejected = dict.fromkeys(tasks, 0)
    t_start = time.perf_counter()
    fixed = family.obs_family is None  # LeRobot's own env type: its features, no observation settings
    features = family.fixed_features(cfg.dataset.image_mode, n_objects) or dataset_features(
        cfg.obs, cfg.dataset.image_mode, n_objects, actions[tasks[0]]
    )
    calibration: dict[str, Any] | None = None  # obs.depth: the depth camera as a calibration file holds it
    if cfg.sticker.enabled and len(tasks) > 1:
        raise ValueError(
            f"--sticker.enabled: record one task per dataset (the markers sit on its objects), got {tasks}"
        )
    painters: list[StickerPainter] = []

    def paint(env: Any, obs: dict, info: dict) -> dict:
        if not painters:  # made at the first reset: the face that looks at the camera then
            painters.append(StickerPainter(env, cfg.sticker, obs))
        return painters[0].paint(obs, info["object_pose"])

    writer = DatasetWriter(root, cfg.dataset, family.fps, features, family.robot_type, cfg.overwrite)
    with writer:
        bar = tqdm(total=cfg.num_episodes * len(tasks), desc="episodes", unit="ep", disable=not cfg.progress)
        for task in tasks:
            env = family.make_env(task, cfg.obs, cfg.episode_length or family.episode_length(task))
            try:
                for attempt in range(cfg.attempts_per_task):
                    if kept[task] >= cfg.num_episodes:
                        break
                    seed = cfg.seed + attempt
                    ok, frames = run_expert_episode(
                        env, experts[task], seed, cfg.steps_after_success, with_image,
                        paint if cfg.sticker.enabled else None, family.clips_actions,
                    )  # fmt: skip
                    if not ok:
                        rejected[task] += 1
                        bar.set_postfix(task=task, rejected=sum(rejected.values()))
                        continue
                    # episode_index counts the saved episodes of the whole dataset, in order.
                    index = writer.add_episode(frames)
                    if cfg.obs.depth and calibration is None:
                        camera = env.builder.camera_calibration()
                        calibration = {"cameras": {cfg.obs.camera_name: camera.to_dict()}}
                    episodes.append(
                        {"episode_index": index, "task": task, "seed": seed, "frames": len(frames)}
                    )
                    kept[task] += 1
                    bar.update(1)
                    bar.set_postfix(
                        task=task,
                        rejected=sum(rejected.values()),
                        fps=f"{writer.frames / (time.perf_counter() - t_start):.0f}",
                    )
            finally:
                env.close()
            if kept[task] < cfg.num_episodes:
                print(
                    f"WARNING: {task}: only {kept[task]}/{cfg.num_episodes} successful episodes in "
                    f"{cfg.attempts_per_task} attempts (raise --max_attempts)."
                )
        bar.close()
        if writer.frames == 0:
            raise RuntimeError("No successful expert episode: nothing to write.")
        sidecar = {
            "env_type": family.env_type,
            "fps": family.fps,
            "tasks": tasks,
            "targets": {t: [str(s) for s in family.targets(t)] for t in tasks},
            # Resolved values: a config compares equal to any other that gives the same observations.
            # (None for LeRobot's env types: nothing but their fixed features to check)
            "obs": None if fixed else cfg.obs.to_dict(),
            "obs_preset": None if fixed else cfg.obs.preset,
            "seed": cfg.seed,
            "steps_after_success": cfg.steps_after_success,
            "episode_length": {t: cfg.episode_length or family.episode_length(t) for t in tasks},
            "kept": kept,
            "rejected": rejected,
            # Per episode_index: the eval env of its task, reset(seed=seed), reproduces its first
            # frame, and the task's scripted expert from there the whole episode.
            "episodes": episodes,
        }
        extra = {}
        if calibration is not None:  # the camera's intrinsics and pose, for lerobot-ximitator-depth-to-cloud
            sidecar["calibration"] = calibration
            extra[CALIBRATION_FILE] = calibration
        if painters:  # the marker and mesh files a person labelling a real recording would write
            extra[MARKERS_FILE] = painters[0].markers_file()
            extra[OBJECTS_FILE] = painters[0].write_meshes(writer.tmp)
        writer.commit(sidecar, extra)
    summary = RecordSummary(
        root, kept, rejected, writer.frames, time.perf_counter() - t_start, recovered=writer.recovered
    )
    if cfg.push_to_hub:
        push_dataset(cfg.dataset.repo_id, root, private=cfg.private)
        summary.pushed = True
    return summary
