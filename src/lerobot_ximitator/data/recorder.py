"""``lerobot-ximitator-record``: record scripted-expert demos (MetaWorld, Fetch, Adroit door) as a LeRobotDataset v3.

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
``meta/x_metaworld.json`` lists, per kept ``episode_index``, its task and reset seed (``"episodes"``).

The dataset is written to a temporary sibling ``.<name>.recording-<pid>-<id>`` of ``--dataset.root`` and
renamed into place only after ``finalize()``; an exception or Ctrl-C leaves nothing at the root and
removes the temporary folder. With ``--overwrite=true`` the old dataset is first renamed aside to
``.<name>.old-<pid>-<id>``; the install commits when the new one is renamed to the root. Ctrl-C between
the two renames puts the old one back at once; a hard kill there (SIGKILL, power loss) leaves the old one
aside, and the next recording into the same root puts it back first (:func:`recover_interrupted_install`,
also callable by hand). Either the old or the new dataset ends up at the root, never neither.

Example::

    lerobot-ximitator-record --task=assembly-v3 --num_episodes=10 --seed=0 \\
        --dataset.repo_id=local/mw_assembly --dataset.root=data/mw_assembly
    lerobot-ximitator-record --task=reach-v3 --obs.preset=dp3 ...   # DP3's camera, crop and state
    lerobot-ximitator-record --task=reach-v3 --obs.cameras='[corner2,gripperPOV]' ...  # two RGB views
    lerobot-ximitator-record --env=fetch --task=push ...   # Fetch's scripted expert, preset fetch
    lerobot-ximitator-record --env=adroit --task=door ...  # the Adroit door expert, preset adroit

Adroit hammer, pen and relocate have no scripted expert here: their demos (and D4RL's door demos) come
from ``lerobot-ximitator-convert-minari``.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import time  # noqa: E402
import uuid  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from lerobot_ximitator.envs.families import env_family  # noqa: E402
from lerobot_ximitator.envs.observation_config import ObservationConfig  # noqa: E402
from lerobot_ximitator.envs.x_robotics_config import (  # noqa: E402
    AdroitObservationConfig,
    FetchObservationConfig,
)
from lerobot_ximitator.features import OBJECT_POSE, OBSERVATION_SIDECAR, POINT_CLOUD  # noqa: E402
from lerobot_ximitator.pose import POSE_DIM, pose_feature_names  # noqa: E402

ACTION_NAMES = ["dx", "dy", "dz", "gripper"]
"""MetaWorld's (and Fetch's) action entries; Adroit's are its actuated joints."""
SIDECAR = OBSERVATION_SIDECAR
IMAGE = "observation.image"
"""The one image of a recording without ``--obs.cameras`` (LeRobot's ``OBS_IMAGE``)."""
IMAGES = "observation.images"
"""Prefix of the per-camera images with ``--obs.cameras`` (LeRobot's ``OBS_IMAGES``)."""


def image_keys(obs: ObservationConfig) -> list[str]:
    """Dataset keys of the images: ``observation.images.<camera>`` per camera, or ``observation.image``."""
    return [f"{IMAGES}.{cam}" for cam in obs.cameras] if obs.cameras else [IMAGE]


@dataclass
class RecordDatasetConfig:
    """Where and how the dataset is written.

    Attributes:
        repo_id: dataset id (``user/name``), also the Hub repo for ``--push_to_hub``.
        root: output folder; default ``$HF_LEROBOT_HOME/<repo_id>``. Must not exist or be empty
            (unless ``--overwrite=true``).
        image_mode: ``video`` (mp4, LeRobot's default), ``image`` (PNG per frame) or ``none`` (no
            ``observation.image`` / ``observation.images.*`` feature, fastest).
        vcodec: video codec for ``image_mode=video`` (LeRobot's default ``libsvtav1``; ``h264`` also works).
        streaming_encoding: encode video while recording instead of from PNGs at each episode's end.
        image_writer_threads: threads writing PNG frames in the background (0: synchronous).
    """

    repo_id: str = "local/x_metaworld"
    root: str | None = None
    image_mode: str = "video"
    vcodec: str = "libsvtav1"
    streaming_encoding: bool = False
    image_writer_threads: int = 0


@dataclass
class RecordConfig:
    """Arguments of ``lerobot-ximitator-record`` (draccus: ``--task=... --dataset.root=...``).

    Attributes:
        env: the env family, ``metaworld`` (default), ``fetch`` or ``adroit`` (``--env=fetch``: the
            defaults are :class:`FetchRecordConfig`'s; ``--env=adroit``: :class:`AdroitRecordConfig`'s,
            task ``door`` only, the other Adroit tasks' demos come from ``lerobot-ximitator-convert-minari``).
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

    def __post_init__(self) -> None:
        env_family(self.env)  # raises for an unknown env
        if self.obs.env_family != self.env:
            raise ValueError(
                f"The observation settings are for {self.obs.env_family} (state {self.obs.state!r}), but "
                f"--env={self.env}: use --obs.preset={self.env if self.env != 'metaworld' else 'default'}."
            )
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


RECORD_CONFIGS: dict[str, type[RecordConfig]] = {
    "metaworld": RecordConfig,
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


# --------------------------------------------------------------------------------------
# Features and episodes
# --------------------------------------------------------------------------------------


def dataset_features(
    obs: ObservationConfig, image_mode: str, n_objects: int, action_names: list[str] | None = None
) -> dict[str, dict[str, Any]]:
    """LeRobotDataset feature spec of a recording (``n_objects`` targets per frame, ``image_mode``
    ``video|image|none``, actions named ``action_names``; default MetaWorld's four)."""
    o = obs
    action_names = list(action_names or ACTION_NAMES)
    feats: dict[str, dict[str, Any]] = {
        POINT_CLOUD: {
            "dtype": "float32",
            "shape": (o.num_points, o.point_dim),
            "names": o.point_names,
        },
        "observation.state": {"dtype": "float32", "shape": (o.state_dim,), "names": o.state_names},
        OBJECT_POSE: {
            "dtype": "float32",
            "shape": (POSE_DIM * n_objects,),
            "names": pose_feature_names(n_objects, frame="world"),
        },
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": action_names},
    }
    if image_mode != "none":
        for key in image_keys(o):
            feats[key] = {
                "dtype": image_mode,
                "shape": (o.image_height, o.image_width, 3),
                "names": ["height", "width", "channels"],
            }
    return feats


def _frame(obs: dict[str, Any], pose: np.ndarray, action: np.ndarray, task: str, with_image: bool) -> dict:
    frame = {
        POINT_CLOUD: obs["point_cloud"],
        "observation.state": obs["agent_pos"],
        OBJECT_POSE: pose,
        "action": action,
        "task": task,
    }
    if with_image:
        pixels = obs["pixels"]
        if isinstance(pixels, dict):  # --obs.cameras: {camera: (H, W, 3)}
            for cam, image in pixels.items():
                frame[f"{IMAGES}.{cam}"] = image
        else:
            frame[IMAGE] = pixels
    return frame


def run_expert_episode(
    env: Any, policy: Any, seed: int, steps_after_success: int, with_image: bool = True
) -> tuple[bool, list[dict]]:
    """One scripted-expert attempt in an eval env (``terminate_on_success=False``), any family.

    Returns ``(success, frames)``; each frame holds the observation before its action, the action
    actually sent (clipped to [-1, 1], float32 (A,)), the object pose, and the task description.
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
        action = np.clip(np.asarray(policy.get_action(env.raw_obs), dtype=np.float32), -1.0, 1.0)
        frames.append(_frame(obs, info["object_pose"], action, env.task_description, with_image))
        obs, _, _, truncated, info = env.step(action)
        if success_at is None and info["is_success"]:
            success_at = t
        if success_at is not None and t - success_at >= steps_after_success:
            break
        if truncated:
            break
    return success_at is not None, frames


# --------------------------------------------------------------------------------------
# Atomic output
# --------------------------------------------------------------------------------------


def _resolve_root(dataset: RecordDatasetConfig) -> Path:
    """The dataset folder: ``dataset.root``, or ``$HF_LEROBOT_HOME/<repo_id>``."""
    if dataset.root is not None:
        return Path(dataset.root).expanduser().absolute()
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return (Path(HF_LEROBOT_HOME) / dataset.repo_id).absolute()


def _check_root(root: Path, overwrite: bool) -> None:
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"--dataset.root {root} exists and is not a directory")
    if root.is_dir() and any(root.iterdir()) and not overwrite:
        raise FileExistsError(
            f"--dataset.root {root} exists and is not empty; pass --overwrite=true to replace it, "
            "or choose another root."
        )


_TOKEN = re.compile(r"^(?P<pid>\d+)-(?P<hex>[0-9a-f]+)$")


def _new_token() -> str:
    """``<pid>-<random hex>``: names one recording's temporary and set-aside folders (paired by it)."""
    return f"{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _recording_dir(root: Path, token: str) -> Path:
    return root.parent / f".{root.name}.recording-{token}"


def _aside_dir(root: Path, token: str) -> Path:
    return root.parent / f".{root.name}.old-{token}"


def _siblings(root: Path, kind: str) -> dict[str, Path]:
    """``{token: path}`` of the ``.<name>.<kind>-<token>`` folders next to ``root``."""
    prefix = f".{root.name}.{kind}-"
    if not root.parent.is_dir():
        return {}
    return {p.name[len(prefix) :]: p for p in sorted(root.parent.glob(prefix + "*"))}


def _owner_alive(token: str) -> bool:
    """True if the process that made ``token`` is another process that still runs (leave its folders)."""
    m = _TOKEN.match(token)
    if m is None:
        return False
    pid = int(m.group("pid"))
    if pid == os.getpid():
        return False  # ours, from an earlier call in this process that could not clean up
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def _is_empty_or_absent(root: Path) -> bool:
    return not root.exists() or (root.is_dir() and not any(root.iterdir()))


def recover_interrupted_install(root: Path | str) -> list[str]:
    """Undo what a recording killed during :func:`_install` left next to ``root``; returns what was done.

    An install commits when the new dataset is renamed to ``root``. So, for each set-aside old dataset
    ``.<name>.old-<token>`` whose owner process is gone: if ``root`` is absent (or an empty folder) the
    install did not commit, and the old dataset is moved back to ``root``; if ``root`` is there, it did,
    and the set-aside copy is deleted. Temporary ``.<name>.recording-<token>`` folders of dead processes
    (unfinished or never installed) are deleted. Folders of processes that still run are left alone.
    """
    root = Path(root).expanduser().absolute()
    done: list[str] = []
    recordings = _siblings(root, "recording")
    for token, old in _siblings(root, "old").items():
        if _owner_alive(token):
            continue
        if _is_empty_or_absent(root):
            if root.is_dir():
                root.rmdir()
            os.replace(old, root)
            done.append(
                f"restored the previous dataset {root} from {old.name}: a recording with --overwrite=true "
                "was killed while replacing it, so its new dataset was never installed"
            )
        else:
            shutil.rmtree(old, ignore_errors=True)
            done.append(
                f"removed {old.name}, the replaced copy of {root} that a killed recording left behind"
            )
    for token, tmp in recordings.items():
        if _owner_alive(token) or not tmp.exists():
            continue
        shutil.rmtree(tmp, ignore_errors=True)
        done.append(f"removed {tmp.name}, the unfinished recording of a killed process")
    return done


def _install(tmp: Path, root: Path, overwrite: bool, token: str) -> None:
    """Move the finished dataset ``tmp`` to ``root`` (replacing an empty or, if allowed, an old one).

    Replacing takes two renames (old -> ``.<name>.old-<token>``, ``tmp`` -> root). If anything, Ctrl-C
    included, interrupts the second, the old one is renamed back before the exception propagates; a
    hard kill between them is undone by the next :func:`recover_interrupted_install`.
    """
    _check_root(root, overwrite)  # again: something may have appeared there while recording
    if root.is_dir() and not any(root.iterdir()):
        root.rmdir()
    if not root.exists():
        os.replace(tmp, root)
        return
    old = _aside_dir(root, token)
    os.replace(root, old)
    try:
        os.replace(tmp, root)
    except BaseException:
        # Not committed: put the old dataset back (if this fails too, recovery does it next run).
        os.replace(old, root)
        raise
    # Committed. A kill during the removal leaves a copy that recovery deletes later.
    shutil.rmtree(old, ignore_errors=True)


def temp_dirs_for(root: Path) -> list[Path]:
    """Temporary folders (unfinished recordings, set-aside old datasets) that recordings into ``root`` use."""
    return sorted([*_siblings(root, "recording").values(), *_siblings(root, "old").values()])


def _write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON so that ``path`` holds either nothing or the whole file (write aside, then rename)."""
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(obj, indent=2))
    os.replace(part, path)


def _hub_offline() -> bool:
    from huggingface_hub import constants

    env = os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")
    return env or bool(getattr(constants, "HF_HUB_OFFLINE", False))


def push_dataset(repo_id: str, root: Path, private: bool = False) -> None:
    """Push a finished local dataset to the Hub; raises RuntimeError (local copy untouched) on failure."""
    later = (
        f"The local dataset is kept at {root}. Push it later, online, with:\n"
        f'  python -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset; '
        f"LeRobotDataset('{repo_id}', root='{root}').push_to_hub()\""
    )
    if _hub_offline():
        raise RuntimeError(f"Cannot push to the Hub: HF_HUB_OFFLINE is set. {later}")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.hub import dataset_card_kwargs

    try:
        LeRobotDataset(repo_id, root=root).push_to_hub(private=private, **dataset_card_kwargs(root, repo_id))
    except Exception as e:  # network, auth, ...
        raise RuntimeError(f"Pushing {repo_id} to the Hub failed ({type(e).__name__}: {e}). {later}") from e


# --------------------------------------------------------------------------------------
# Recording
# --------------------------------------------------------------------------------------


class DatasetWriter:
    """Writes a LeRobotDataset so that ``root`` ends up holding either the whole new dataset or what it had.

    Use as a context manager. Entering undoes what an earlier, killed writer into the same root left
    (:func:`recover_interrupted_install`; the messages are in ``recovered``), raises FileExistsError if the
    root is occupied (and not ``overwrite``), and creates the dataset in a temporary sibling of the root.
    :meth:`add_episode` adds one episode; :meth:`commit` finalizes it, writes the sidecar and installs it
    at the root. Leaving the block without a commit (an exception, Ctrl-C) removes the temporary folder
    and leaves the root as it was. Used by the recorder and by the Minari converter.

    Args:
        root: final dataset folder.
        dataset: output settings (repo id, image mode, codec, writer threads).
        fps: dataset fps (the env family's control rate).
        features: LeRobotDataset feature spec (:func:`dataset_features`).
        robot_type: the dataset's ``robot_type``.
        overwrite: replace a non-empty ``root``.
    """

    def __init__(
        self,
        root: Path,
        dataset: RecordDatasetConfig,
        fps: int,
        features: dict[str, dict[str, Any]],
        robot_type: str,
        overwrite: bool = False,
    ) -> None:
        self.root, self.cfg, self.fps, self.features = root, dataset, fps, features
        self.robot_type, self.overwrite = robot_type, overwrite
        self.recovered: list[str] = []
        self.token = _new_token()
        self.tmp = _recording_dir(root, self.token)
        self.ds: Any = None
        self.installed = False
        self.episodes = 0
        self.frames = 0

    def __enter__(self) -> "DatasetWriter":
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.recovered = recover_interrupted_install(self.root)
        for message in self.recovered:
            print(f"Recovered: {message}")
        _check_root(self.root, self.overwrite)
        self.root.parent.mkdir(parents=True, exist_ok=True)
        with_image = self.cfg.image_mode != "none"
        create_kwargs: dict[str, Any] = {}
        if self.cfg.image_mode == "video":
            from lerobot.configs.video import RGBEncoderConfig

            create_kwargs["rgb_encoder"] = RGBEncoderConfig(vcodec=self.cfg.vcodec)
            create_kwargs["streaming_encoding"] = self.cfg.streaming_encoding
        try:
            self.ds = LeRobotDataset.create(
                repo_id=self.cfg.repo_id,
                fps=self.fps,
                features=self.features,
                root=self.tmp,
                robot_type=self.robot_type,
                use_videos=self.cfg.image_mode == "video",
                image_writer_threads=self.cfg.image_writer_threads if with_image else 0,
                **create_kwargs,
            )
        except BaseException:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise
        return self

    def add_episode(self, frames: list[dict]) -> int:
        """Add one episode's frames; returns its ``episode_index``."""
        for frame in frames:
            self.ds.add_frame(frame)
        self.ds.save_episode()
        self.episodes += 1
        self.frames += len(frames)
        return self.episodes - 1

    def commit(self, sidecar: dict[str, Any]) -> None:
        """Finalize, write ``sidecar`` to ``meta/x_metaworld.json`` and install the dataset at the root."""
        if self.frames == 0:
            raise RuntimeError("No episode to write: nothing was installed.")
        self.ds.finalize()
        _write_json_atomic(self.tmp / SIDECAR, sidecar)
        images = self.tmp / "images"
        if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
            shutil.rmtree(images)  # video mode leaves empty per-camera PNG folders behind
        _install(self.tmp, self.root, self.overwrite, self.token)
        self.installed = True

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if not self.installed:
            if self.ds is not None:
                # Finalize the half-written copy now, so its writer's __del__ cannot recreate files later.
                with contextlib.suppress(Exception):
                    self.ds.finalize()
            shutil.rmtree(self.tmp, ignore_errors=True)
        if exc_type is KeyboardInterrupt:
            if self.installed:
                print(f"\nInterrupted after the new dataset was installed at {self.root}.")
            else:
                print(
                    f"\nInterrupted: nothing was written to {self.root}; what was there before is unchanged."
                )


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
    root = _resolve_root(cfg.dataset)
    with_image = cfg.dataset.image_mode != "none"
    episodes: list[dict[str, Any]] = []
    kept = dict.fromkeys(tasks, 0)
    rejected = dict.fromkeys(tasks, 0)
    t_start = time.perf_counter()
    features = dataset_features(cfg.obs, cfg.dataset.image_mode, n_objects, actions[tasks[0]])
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
                        env, experts[task], seed, cfg.steps_after_success, with_image
                    )
                    if not ok:
                        rejected[task] += 1
                        bar.set_postfix(task=task, rejected=sum(rejected.values()))
                        continue
                    # episode_index counts the saved episodes of the whole dataset, in order.
                    index = writer.add_episode(frames)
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
        writer.commit(
            {
                "env_type": family.env_type,
                "fps": family.fps,
                "tasks": tasks,
                "targets": {t: [str(s) for s in family.targets(t)] for t in tasks},
                # Resolved values: a config compares equal to any other that gives the same observations.
                "obs": cfg.obs.to_dict(),
                "obs_preset": cfg.obs.preset,
                "seed": cfg.seed,
                "steps_after_success": cfg.steps_after_success,
                "episode_length": {t: cfg.episode_length or family.episode_length(t) for t in tasks},
                "kept": kept,
                "rejected": rejected,
                # Per episode_index: the eval env of its task, reset(seed=seed), reproduces its first
                # frame, and the task's scripted expert from there the whole episode.
                "episodes": episodes,
            }
        )
    summary = RecordSummary(
        root, kept, rejected, writer.frames, time.perf_counter() - t_start, recovered=writer.recovered
    )
    if cfg.push_to_hub:
        push_dataset(cfg.dataset.repo_id, root, private=cfg.private)
        summary.pushed = True
    return summary


def _record_cli(cfg: RecordConfig) -> RecordSummary:
    with contextlib.suppress(Exception):  # the per-episode "Map: ..." bars of `datasets` drown our own
        from datasets.utils.logging import disable_progress_bar

        disable_progress_bar()
    summary = record(cfg)
    print(summary.format())
    return summary


def _env_from_argv(argv: list[str]) -> str:
    """The value of ``--env`` on the command line (``--env=fetch`` or ``--env fetch``); default metaworld."""
    for i, arg in enumerate(argv):
        if arg.startswith("--env="):
            return arg.split("=", 1)[1].strip()
        if arg == "--env" and i + 1 < len(argv):
            return argv[i + 1].strip()
    return "metaworld"


def run_cli(entry: Any) -> None:
    """Run a draccus entry point (``parser.wrap()(fn)``) with our exit codes: a clear one-line error and
    exit 1 for bad input (missing files, bad values, failed runs), 2 for unparsable arguments, 130 on
    Ctrl-C. Shared by the recorder and the Minari converter."""
    import sys

    from draccus.utils import DraccusException

    try:
        entry()
    except (FileExistsError, FileNotFoundError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except DraccusException as e:
        # draccus wraps our configs' ValueErrors ("Couldn't instantiate class ..."): show the reason.
        cause = e.__cause__ if isinstance(e.__cause__, ValueError) else e
        print(f"error: {cause}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def main() -> None:
    """Console entry point ``lerobot-ximitator-record`` (``--help`` lists every option)."""
    import sys

    from lerobot.configs import parser

    def entry() -> None:
        env = _env_from_argv(sys.argv[1:])
        if env not in RECORD_CONFIGS:
            raise ValueError(f"Unknown env {env!r}; choose one of {list(RECORD_CONFIGS)} (e.g. --env=fetch)")
        config_class = RECORD_CONFIGS[env]

        def run(cfg: config_class) -> RecordSummary:  # type: ignore[valid-type]
            return _record_cli(cfg)

        parser.wrap()(run)()

    run_cli(entry)


if __name__ == "__main__":
    main()
