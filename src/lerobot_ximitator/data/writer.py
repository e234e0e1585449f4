"""Writing a LeRobot dataset so that it is either all there or not there: the recorder's and the converters' output.

* :func:`dataset_features` / :func:`dataset_frame`: the features of a recording made through our envs and
  one frame of it (point cloud, state, object pose, action, images, task);
* :class:`DatasetWriter`: a LeRobotDataset written to a temporary sibling of its root and installed only
  after ``finalize()``, with the sidecar :data:`~lerobot_ximitator.features.DATASET_SIDECAR`;
* :func:`recover_interrupted_install`: what a killed writer left next to a root, undone;
* :func:`resolve_root`, :func:`push_dataset`, :func:`write_json_atomic`.

An exception or Ctrl-C leaves nothing at the root and removes the temporary folder. With
``overwrite`` the old dataset is first renamed aside to ``.<name>.old-<pid>-<id>``; the install commits
when the new one is renamed to the root. Ctrl-C between the two renames puts the old one back at once;
a hard kill there (SIGKILL, power loss) leaves the old one aside, and the next writer into the same root
puts it back first. Either the old or the new dataset ends up at the root, never neither.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.features import DATASET_SIDECAR, OBJECT_POSE, POINT_CLOUD, point_cloud_feature
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.settings import with_carried_info
from lerobot_ximitator.pose import object_pose_feature

ACTION_NAMES = ["dx", "dy", "dz", "gripper"]
"""MetaWorld's (and Fetch's) action entries; Adroit's are its actuated joints."""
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


def dataset_features(
    obs: ObservationConfig, image_mode: str, n_objects: int, action_names: list[str] | None = None
) -> dict[str, dict[str, Any]]:
    """LeRobotDataset feature spec of a recording (``n_objects`` targets per frame, ``image_mode``
    ``video|image|none``, actions named ``action_names``; default MetaWorld's four).

    With ``obs.depth``: no point cloud, but ``camera_name``'s depth as LeRobot stores a RealSense's,
    ``observation.images.<camera>_depth`` (H, W, 1) with ``info.is_depth_map`` (uint16 millimetres in,
    LeRobot's 12-bit depth video out), next to that camera's colour image.
    """
    o = obs
    action_names = list(action_names or ACTION_NAMES)
    feats: dict[str, dict[str, Any]] = {}
    if o.depth:
        if image_mode == "none":
            raise ValueError("obs.depth records depth images: give --dataset.image_mode=video (or image)")
        feats[f"{IMAGES}.{o.camera_name}_depth"] = {
            "dtype": image_mode,
            "shape": (o.image_height, o.image_width, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        }
    else:
        feats[POINT_CLOUD] = point_cloud_feature(o.num_points, o.point_dim)  # stored flat: (P*C,)
    feats.update({
        "observation.state": {"dtype": "float32", "shape": (o.state_dim,), "names": o.state_names},
        OBJECT_POSE: object_pose_feature(n_objects),
        "action": {"dtype": "float32", "shape": (len(action_names),), "names": action_names},
    })  # fmt: skip
    if image_mode != "none":
        for key in image_keys(o):
            feats[key] = {
                "dtype": image_mode,
                "shape": (o.image_height, o.image_width, 3),
                "names": ["height", "width", "channels"],
            }
    return feats


def dataset_frame(
    obs: dict[str, Any], pose: np.ndarray, action: np.ndarray, task: str, with_image: bool
) -> dict:
    """One dataset frame of an env observation (point cloud or depth images, state, pose, action, images)."""
    frame = {
        "observation.state": obs["agent_pos"],
        OBJECT_POSE: pose,
        "action": action,
        "task": task,
    }
    if "point_cloud" in obs:
        frame[POINT_CLOUD] = np.asarray(obs["point_cloud"]).reshape(-1)  # (P, C) -> the stored (P*C,)
    for key in obs:
        if key.endswith("_depth"):  # an RGB-D camera's depth (obs.depth), named as LeRobot names it
            frame[f"{IMAGES}.{key}"] = obs[key]
    if with_image:
        pixels = obs["pixels"]
        if isinstance(pixels, dict):  # --obs.cameras: {camera: (H, W, 3)}
            for cam, image in pixels.items():
                frame[f"{IMAGES}.{cam}"] = image
        else:
            frame[IMAGE] = pixels
    return frame


def resolve_root(dataset: RecordDatasetConfig) -> Path:
    """The dataset folder: ``dataset.root``, or ``$HF_LEROBOT_HOME/<repo_id>``."""
    if dataset.root is not None:
        return Path(dataset.root).expanduser().absolute()
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return (Path(HF_LEROBOT_HOME) / dataset.repo_id).absolute()


def check_root(root: Path, overwrite: bool) -> None:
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
    check_root(root, overwrite)  # again: something may have appeared there while recording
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


@contextlib.contextmanager
def staged_dataset(root: Path, overwrite: bool = False):
    """``with staged_dataset(root) as tmp:`` write a whole dataset into ``tmp`` (a fresh sibling path of
    ``root`` that does not exist yet), and it is installed at ``root`` when the block ends; an exception or
    Ctrl-C removes it and leaves ``root`` as it was. For writers that make the dataset themselves (LeRobot's
    dataset tools); :class:`DatasetWriter` does the same around ``LeRobotDataset.create``."""
    root = Path(root).expanduser().absolute()
    recover_interrupted_install(root)
    check_root(root, overwrite)
    root.parent.mkdir(parents=True, exist_ok=True)
    token = _new_token()
    tmp = _recording_dir(root, token)
    try:
        yield tmp
        _install(tmp, root, overwrite, token)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def temp_dirs_for(root: Path) -> list[Path]:
    """Temporary folders (unfinished recordings, set-aside old datasets) that recordings into ``root`` use."""
    return sorted([*_siblings(root, "recording").values(), *_siblings(root, "old").values()])


def write_dataset_metadata(
    root: Path, sidecar: dict[str, Any], extra_files: dict[str, Any] | None = None
) -> None:
    """Write what this package knows about the finished dataset at ``root``: its carried fields into
    ``meta/info.json`` (:func:`~lerobot_ximitator.observation.settings.with_carried_info`), ``sidecar``
    to :data:`~lerobot_ximitator.features.DATASET_SIDECAR`, and ``extra_files`` ({path: JSON})."""
    info_path = root / "meta" / "info.json"
    write_json_atomic(info_path, with_carried_info(json.loads(info_path.read_text()), sidecar))
    write_json_atomic(root / DATASET_SIDECAR, sidecar)
    for rel, obj in (extra_files or {}).items():
        write_json_atomic(root / rel, obj)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON so that ``path`` holds either nothing or the whole file (write aside, then rename)."""
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(obj, indent=2))
    os.replace(part, path)


def hub_offline() -> bool:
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
    if hub_offline():
        raise RuntimeError(f"Cannot push to the Hub: HF_HUB_OFFLINE is set. {later}")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_ximitator.cards import dataset_card_kwargs

    try:
        LeRobotDataset(repo_id, root=root).push_to_hub(private=private, **dataset_card_kwargs(root, repo_id))
    except Exception as e:  # network, auth, ...
        raise RuntimeError(f"Pushing {repo_id} to the Hub failed ({type(e).__name__}: {e}). {later}") from e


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

    def __enter__(self) -> DatasetWriter:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.recovered = recover_interrupted_install(self.root)
        for message in self.recovered:
            print(f"Recovered: {message}")
        check_root(self.root, self.overwrite)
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

    def commit(self, sidecar: dict[str, Any], extra_files: dict[str, Any] | None = None) -> None:
        """Finalize, write ``sidecar`` and ``extra_files`` (:func:`write_dataset_metadata`) and install the
        dataset at the root."""
        if self.frames == 0:
            raise RuntimeError("No episode to write: nothing was installed.")
        self.ds.finalize()
        write_dataset_metadata(self.tmp, sidecar, extra_files)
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
