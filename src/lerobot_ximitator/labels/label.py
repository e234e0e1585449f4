"""``lerobot-ximitator-label-poses``: label ``observation.object_pose`` on a LeRobot dataset recorded without a simulator.

Two estimators, chosen with ``--method``:

* ``marker``: each frame, each object's ArUco marker in the calibrated colour images
  (:mod:`.markers`); a frame where no camera sees it has no measurement.
* ``track``: the object's mesh tracked in the depth images (:mod:`.tracking`), started from a given
  pose (``--initial_poses``) or the first frame its marker is seen, and re-started from the marker
  wherever the track is lost (``--markers`` present). The poses are those of the mesh's frame.

Frames without a pose are filled when the gap is at most ``--max_gap`` frames (:mod:`.trajectory`: interpolated
on SE(3), or held at an episode's ends) and refused, with the frames listed, when longer; with
``--drop_refused=true`` the refused episodes are left out of the copy instead (LeRobot's ``delete_episodes``;
the report and the copy's ``meta/x_imitator.json`` list them). The labels go into a copy of the dataset
through :func:`~lerobot_ximitator.data.object_pose.add_object_pose` (validated, installed only once whole).
Each run writes a report (``--report_dir``): per episode and object, every frame's source (measured,
interpolated, held) and quality, the flagged frames with the reason, a plot, and, where the dataset already
holds poses (a simulator recording), the labels' error against them.

Long on purpose: the command's config (every option documented), each method's set-up and the report are one
flow from dataset to labelled copy; the estimators themselves live in their own modules.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.data.depth_converter import find_calibration
from lerobot_ximitator.data.writer import (
    RecordDatasetConfig,
    resolve_root,
    staged_dataset,
    write_dataset_metadata,
    write_json_atomic,
)
from lerobot_ximitator.features import CALIBRATION_FILE, MARKERS_FILE, OBJECT_POSE, OBJECTS_FILE
from lerobot_ximitator.labels.markers import (
    CORNER_REFINEMENTS,
    MarkerEstimator,
    MarkerObservation,
    load_markers,
)
from lerobot_ximitator.labels.refused import drop_episodes, without_episodes
from lerobot_ximitator.labels.report import (
    EpisodeLabels,
    LabelSummary,
    animate_episode,
    error_summary,
    errors_per_frame,
    plot_episode,
    quality_dict,
    summary_of,
)
from lerobot_ximitator.labels.tracking import (
    DepthTracker,
    TrackSettings,
    load_object_model,
    load_objects_file,
    predict_pose,
)
from lerobot_ximitator.labels.trajectory import LabelGapError, fill_gaps, smooth
from lerobot_ximitator.observation.depth import DEPTH_SUFFIX, CloudSettings, DepthCloudMaker
from lerobot_ximitator.observation.settings import dataset_info
from lerobot_ximitator.pose import POSE_DIM, pose9d_from_matrix_np, transform_errors_np

METHODS = ("marker", "track")
IMAGES = "observation.images"


@dataclass
class LabelPosesConfig:
    """Arguments of ``lerobot-ximitator-label-poses``.

    Attributes:
        repo_id, root: the dataset to label (``root`` None: ``$HF_LEROBOT_HOME/<repo_id>``).
        method: ``marker`` or ``track`` (see the module doc).
        calibration: the cameras' calibration file (docs/rgbd.md); default: the dataset's own.
        markers: the markers file (docs/labels.md); default: the dataset's ``meta/markers.json`` if any.
        objects: the objects file with each object's mesh (``track``); default: ``meta/objects.json``.
        initial_poses: ``track``: a JSON file ``{"<episode>": [4x4 per object]}`` of each episode's first
            frame; episodes it lacks start where their marker is first seen.
        marker_depth: refine marker poses with the depth image registered to the colour image, where the
            dataset has one (:func:`~.markers.refine_with_depth`).
        marker_corners: how ArUco refines a marker's corners: ``auto`` (``contour`` where the pose is refined
            with depth and no marker edge lies along an image axis, else ``subpix``), ``contour``, ``subpix``,
            ``apriltag`` or ``none`` (:class:`~.markers.MarkerEstimator`).
        max_marker_step_m, max_marker_step_deg: ``marker``: a pose that moved more than this per frame
            since the last measured one is flagged (a misread marker); generous: a lifted block moves 4-5 cm
            per frame at Fetch's 25 Hz.
        max_marker_offset_m, max_marker_offset_deg: ``track`` with markers: a frame whose tracked pose and
            marker pose differ by more is flagged (one of the two is wrong).
        max_gap: longest run of frames without a pose that is filled (longer: refused).
        drop_refused: leave the refused episodes out of the copy (listed in the report and the copy's
            metadata) instead of writing nothing; the other episodes keep their order, renumbered.
        smooth_window: odd number of frames of the SE(3) smoothing (1: none).
        pixel_stride: every k-th depth pixel row and column becomes a scene point (``track``).
        depth_min, depth_max: valid depth (m).
        track: ICP and lost-track thresholds (:class:`~.tracking.TrackSettings`).
        report_dir: where the report goes; default ``<output root>.labels``.
        animate: also animate each episode (the depth cloud with the labels' axes, lerobot-ximitator-viz).
        replace_existing: the dataset already has ``observation.object_pose``: replace it (the report
            then compares the labels with the poses replaced).
        output: the labelled copy (``--output.repo_id``, ``--output.root``).
        overwrite: replace a non-empty ``--output.root``.
        progress: show a progress bar.
    """

    repo_id: str = ""
    root: str | None = None
    method: str = "marker"
    calibration: str | None = None
    markers: str | None = None
    objects: str | None = None
    initial_poses: str | None = None
    marker_depth: bool = True
    marker_corners: str = "auto"
    max_marker_step_m: float = 0.1
    max_marker_step_deg: float = 30.0
    max_marker_offset_m: float = 0.01
    max_marker_offset_deg: float = 5.0
    max_gap: int = 5
    drop_refused: bool = False
    smooth_window: int = 1
    pixel_stride: int = 1
    depth_min: float = 0.1
    depth_max: float = 2.0
    track: TrackSettings = field(default_factory=TrackSettings)
    report_dir: str | None = None
    animate: bool = False
    replace_existing: bool = False
    output: RecordDatasetConfig = field(default_factory=lambda: RecordDatasetConfig(repo_id="local/labelled"))
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"--method must be one of {METHODS}, got {self.method!r}")
        if self.marker_corners not in ("auto", *CORNER_REFINEMENTS):
            raise ValueError(f"--marker_corners must be auto or one of {CORNER_REFINEMENTS}, got {self.marker_corners!r}")  # fmt: skip
        if self.max_gap < 0 or self.smooth_window < 1 or self.smooth_window % 2 == 0 or self.pixel_stride < 1:
            raise ValueError("need max_gap >= 0, an odd smooth_window >= 1 and pixel_stride >= 1")


class PoseLabeller:
    """Labels the episodes of one dataset (see the module doc); :meth:`label_episode` does one.

    Args:
        cfg: the labelling settings.
        dataset: the ``LeRobotDataset`` to label.
    """

    def __init__(self, cfg: LabelPosesConfig, dataset: Any) -> None:
        self.cfg, self.ds = cfg, dataset
        root, features = Path(dataset.root), dataset.meta.features
        self.features = features
        sidecar = dataset_info(features, root)
        self.calibration, self.calibration_source = find_calibration(
            cfg.calibration, root, sidecar, cfg.repo_id
        )
        markers_path = Path(cfg.markers) if cfg.markers else root / MARKERS_FILE
        self.markers = load_markers(markers_path) if (cfg.markers or markers_path.is_file()) else None
        self.markers_path = markers_path if self.markers else None
        self.n_objects = self._object_count()
        self.marker_cameras = self._marker_cameras() if self.markers else {}
        # cameras whose colour image is registered to their depth image: marker poses refined with depth
        self.marker_depth_cameras = [c for c in self.marker_cameras if cfg.marker_depth and self.calibration[c].color
                                     and f"{IMAGES}.{c}{DEPTH_SUFFIX}" in self.features]  # fmt: skip
        self.estimator = MarkerEstimator(self.markers, {n: self.calibration[n] for n in self.marker_cameras}, corner_refinement=cfg.marker_corners) if self.markers else None  # fmt: skip
        self.models, self.initial_poses, self.maker = [], {}, None
        if cfg.method == "marker" and self.markers is None:
            raise FileNotFoundError(f"--method=marker needs the markers file: {markers_path} does not exist; pass "
                                    "--markers=<file> (docs/labels.md)")  # fmt: skip
        if cfg.method == "track":
            self._setup_tracking(root)

    def _object_count(self) -> int:
        n = len(self.markers.objects) if self.markers is not None else None
        if OBJECT_POSE in self.features:
            existing = int(self.features[OBJECT_POSE]["shape"][0]) // POSE_DIM
            if n is not None and n != existing:
                raise ValueError(
                    f"the markers file lists {n} objects, the dataset's {OBJECT_POSE} {existing}"
                )
            n = existing if n is None else n
        return n or 0

    def _marker_cameras(self) -> dict[str, str]:
        """``{calibrated camera: its colour image key}`` (``color`` of a depth camera, else its own name)."""
        out = {}
        for name, calib in self.calibration.items():
            key = f"{IMAGES}.{calib.color or name}"
            if key in self.features and self.features[key]["dtype"] in ("video", "image"):
                out[name] = key
        if not out:
            images = sorted(k for k, f in self.features.items() if f["dtype"] in ("video", "image"))
            raise ValueError(f"no calibrated camera has a colour image in {self.cfg.repo_id} (calibrated: "
                             f"{sorted(self.calibration)}; images: {images}): name the colour camera with \"color\" "
                             "in the calibration, or calibrate the colour camera under its image's name")  # fmt: skip
        return out

    def _setup_tracking(self, root: Path) -> None:
        cfg = self.cfg
        objects_path = Path(cfg.objects) if cfg.objects else root / OBJECTS_FILE
        objects = load_objects_file(objects_path)
        if self.n_objects and len(objects) != self.n_objects:
            raise ValueError(
                f"{objects_path} lists {len(objects)} objects, the markers / poses {self.n_objects}"
            )
        self.n_objects = len(objects)
        self.models = [
            load_object_model(o["mesh"], float(o.get("mesh_unit_m", 1.0)), o.get("name")) for o in objects
        ]
        self.depth_cameras = {
            n: c for n, c in self.calibration.items() if f"{IMAGES}.{n}{DEPTH_SUFFIX}" in self.features
        }
        if not self.depth_cameras:
            raise ValueError(f"--method=track needs depth images ({IMAGES}.<camera>{DEPTH_SUFFIX}) of a calibrated "
                             f"camera; {cfg.repo_id} has none for {sorted(self.calibration)}")  # fmt: skip
        settings = CloudSettings(num_points=1024, depth_min=cfg.depth_min, depth_max=cfg.depth_max,
                                 crop_min=[-1e3] * 3, crop_max=[1e3] * 3, pixel_stride=cfg.pixel_stride)  # fmt: skip
        self.maker = DepthCloudMaker(self.depth_cameras, settings)
        self.views = [
            (np.asarray(c.camera_to_base, np.float64), c.intrinsics) for c in self.depth_cameras.values()
        ]
        if cfg.initial_poses:
            data = json.loads(Path(cfg.initial_poses).read_text())
            self.initial_poses = {
                int(e): np.asarray(p, np.float64).reshape(-1, 4, 4) for e, p in data.items()
            }
        elif self.markers is None:
            raise ValueError(
                "--method=track starts from a pose: give --initial_poses=<file> or a markers file"
            )
        for obj in objects:
            if obj.get("initial_pose") is not None:
                raise ValueError(
                    "an objects file's initial_pose holds for one episode only: give --initial_poses"
                )

    def _markers_in(
        self, item: dict[str, Any], previous: list[np.ndarray | None]
    ) -> list[MarkerObservation | None]:
        images = {c: item[k].numpy() for c, k in self.marker_cameras.items()}
        depths = {c: item[f"{IMAGES}.{c}{DEPTH_SUFFIX}"].numpy() for c in self.marker_depth_cameras}
        return self.estimator.estimate(images, previous, depths)

    # -- one episode ---------------------------------------------------------------------

    def episode_range(self, episode: int) -> range:
        eps = self.ds.meta.episodes
        return range(int(eps["dataset_from_index"][episode]), int(eps["dataset_to_index"][episode]))

    def label_episode(self, episode: int) -> EpisodeLabels:
        """Estimate, fill and (optionally) smooth one episode's poses; ``error`` set for a refused gap."""
        cfg, n = self.cfg, self.n_objects
        frames = self.episode_range(episode)
        t_len = len(frames)
        marker_obs: list[list[MarkerObservation | None]] = []
        raw = np.tile(np.eye(4), (t_len, n, 1, 1))
        good = np.zeros((t_len, n), bool)
        quality: list[list[dict[str, Any]]] = [[] for _ in range(n)]
        trackers = (
            [DepthTracker(m, self.views, cfg.track) for m in self.models] if cfg.method == "track" else []
        )
        previous: list[np.ndarray | None] = [None] * n
        last_good = [-1] * n
        before: list[np.ndarray | None] = [None] * n  # the good pose one frame before previous, if any
        for t, index in enumerate(frames):
            item = self.ds[index]
            seen = self._markers_in(item, previous) if self.estimator else [None] * n
            marker_obs.append(seen)
            if cfg.method == "marker":
                for k in range(n):
                    entry = quality_dict(seen[k], "marker not seen")
                    if seen[k] is not None and previous[k] is not None:  # a jump: a misread marker
                        since = t - last_good[k]
                        step_m, step_deg = (float(v) for v in transform_errors_np(seen[k].pose, previous[k]))
                        if (
                            step_m > cfg.max_marker_step_m * since
                            or step_deg > cfg.max_marker_step_deg * since
                        ):
                            entry = quality_dict(None, f"marker pose jumped {step_m * 100:.1f} cm / {step_deg:.1f} deg "
                                                       f"in {since} frame(s)")  # fmt: skip
                    if entry["ok"]:
                        raw[t, k], good[t, k], previous[k], last_good[k] = seen[k].pose, True, seen[k].pose, t
                    quality[k].append(entry)
                continue
            depths = {c: item[f"{IMAGES}.{c}{DEPTH_SUFFIX}"].numpy() for c in self.depth_cameras}
            scene = np.concatenate([self.maker.camera_points(c, d) for c, d in depths.items()])
            for k, tracker in enumerate(trackers):
                start = previous[k]
                if start is None:
                    given = self.initial_poses.get(episode)
                    start = given[k] if given is not None and t == 0 else (seen[k].pose if seen[k] else None)
                    if start is None:
                        quality[k].append(quality_dict(None, "no initial pose yet (marker not seen)"))
                        continue
                since = t - last_good[k] if last_good[k] >= 0 else 1  # the object moves on while lost
                # two good frames in a row: also try their motion carried on
                starts = (predict_pose(before[k], start),) if since == 1 and before[k] is not None else ()
                if seen[k] is not None:  # and from the marker: a track that slid finds its way back
                    starts = (*starts, seen[k].pose)
                confirmed = seen[k] is not None  # the marker checks this frame's pose below
                pose, q = tracker.step(scene, start, frames_since=since, starts=starts, confirmed=confirmed)
                if not q.ok and confirmed and previous[k] is not None:
                    pose2, q2 = tracker.step(scene, seen[k].pose, frames_since=1, confirmed=True)
                    if q2.ok:
                        pose, q = pose2, q2
                        q.extra["reinitialised_from_marker"] = 1.0
                if q.ok and seen[k] is not None:  # two estimators: where they disagree, trust neither
                    off_m, off_deg = (float(v) for v in transform_errors_np(pose, seen[k].pose))
                    q.extra["marker_offset_mm"] = round(off_m * 1000, 2)
                    if off_m > cfg.max_marker_offset_m or off_deg > cfg.max_marker_offset_deg:
                        q.ok, q.reason = False, (f"track and marker differ by {off_m * 1000:.1f} mm / {off_deg:.1f} deg "
                                                 f"(> {cfg.max_marker_offset_m * 1000:.0f} mm / {cfg.max_marker_offset_deg:.0f} deg)")  # fmt: skip
                if q.ok:
                    before[k] = previous[k] if last_good[k] == t - 1 else None
                    raw[t, k], good[t, k], previous[k], last_good[k] = pose, True, pose, t
                quality[k].append(quality_dict(q))
        poses = raw.copy()
        objects, errors = [], []
        for k in range(n):
            what = f"episode {episode}, object {k}"
            entry: dict[str, Any] = {"object": k, "measured": int(good[:, k].sum()), "frames": t_len,
                                     "flagged": [{"frame": t, "reason": quality[k][t].get("reason", "")}
                                                 for t in range(t_len) if not good[t, k]]}  # fmt: skip
            track = smooth(raw[:, k], good[:, k], cfg.smooth_window)
            try:
                filled = fill_gaps(track, good[:, k], cfg.max_gap, what)
                poses[:, k] = filled.poses
                entry["interpolated"] = [t for t, s in enumerate(filled.source) if s == "interpolated"]
                entry["held"] = [t for t, s in enumerate(filled.source) if s == "held"]
            except LabelGapError as e:
                errors.append(str(e))
                entry["refused"] = str(e)
            entry["quality"] = quality[k]
            objects.append(entry)
        return EpisodeLabels(episode, poses, objects, "; ".join(errors) or None)


# -- the whole dataset -------------------------------------------------------------------


def label_dataset(cfg: LabelPosesConfig, report_dir: Path) -> tuple[np.ndarray, list[EpisodeLabels], Any]:
    """Label every episode; write the report. Returns (labels (N, 9n) float32 in dataset order, episodes,
    the dataset). Raises LabelGapError (after writing the report) if any episode has a gap too long."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    if not cfg.repo_id:
        raise ValueError(
            "give the dataset to label: --repo_id=<user>/<name> (and --root=<folder> for a local one)"
        )
    ds = LeRobotDataset(cfg.repo_id, root=cfg.root)
    if OBJECT_POSE in ds.meta.features and not cfg.replace_existing:
        raise ValueError(f"{cfg.repo_id} already has {OBJECT_POSE}: pass --replace_existing=true to replace it (the "
                         "report then compares), or remove it with lerobot-edit-dataset --operation.type=remove_feature")  # fmt: skip
    labeller = PoseLabeller(cfg, ds)
    report_dir.mkdir(parents=True, exist_ok=True)
    n = labeller.n_objects
    labels = np.zeros((ds.meta.total_frames, n * POSE_DIM), np.float32)
    episodes = []
    for ep in tqdm(range(ds.meta.total_episodes), desc="episodes", disable=not cfg.progress):
        result = labeller.label_episode(ep)
        frames = labeller.episode_range(ep)
        labels[frames.start : frames.stop] = pose9d_from_matrix_np(result.poses[..., :3, :3], result.poses[..., :3, 3]).reshape(len(frames), -1)  # fmt: skip
        plot_episode(result, report_dir / f"episode_{ep:06d}.png")
        if cfg.animate:
            animate_episode(labeller, result, report_dir / f"episode_{ep:06d}.gif")
        episodes.append(result)
    report: dict[str, Any] = {
        "dataset": {"repo_id": cfg.repo_id, "root": str(ds.root)}, "method": cfg.method,
        "settings": asdict(cfg), "calibration": labeller.calibration_source,
        "markers": str(labeller.markers_path) if labeller.markers_path else None,
        "episodes": [{"episode": e.episode, "error": e.error, "objects": e.objects} for e in episodes],
    }  # fmt: skip
    refused = [e.episode for e in episodes if e.error]
    if OBJECT_POSE in ds.meta.features:
        truth = np.stack(ds.hf_dataset.with_format("numpy")[OBJECT_POSE]).astype(np.float64)
        filled = np.ones(len(labels), bool)  # a refused episode's unfilled frames hold no label to score
        for e in refused:
            frames = labeller.episode_range(e)
            filled[frames.start : frames.stop] = False
        if filled.any():
            report["errors_vs_existing"] = error_summary(labels[filled], truth[filled])
        measured = np.concatenate(
            [np.array([f["ok"] for f in obj["quality"]]) for e in episodes for obj in e.objects]
        )
        if measured.any():  # the measured frames only (no interpolated / held ones)
            per_frame = np.concatenate(
                [errors_per_frame(labels, truth, labeller.episode_range(e.episode)) for e in episodes]
            )
            report["errors_vs_existing_measured"] = summary_of(per_frame[measured])
            # what a lost track that went unflagged would show: a measured frame off by over 1 cm / 5 deg
            bad = measured & ((per_frame[:, 0] > 10.0) | (per_frame[:, 1] > 5.0))
            report["errors_vs_existing_measured"]["over_1cm_or_5deg"] = int(bad.sum())
    report["refused_episodes"] = refused
    report["dropped_episodes"] = refused if cfg.drop_refused else []
    write_json_atomic(report_dir / "report.json", report)
    failed = [e.error for e in episodes if e.error]
    if failed and cfg.drop_refused and len(failed) == len(episodes):
        raise LabelGapError(f"every episode ({len(episodes)}) has gaps too long to fill, so --drop_refused=true "
                            f"leaves nothing to write (report: {report_dir / 'report.json'}): " + " | ".join(failed))  # fmt: skip
    if failed and not cfg.drop_refused:
        raise LabelGapError(f"{len(failed)} of {len(episodes)} episodes have gaps too long to fill (report: "
                            f"{report_dir / 'report.json'}): " + " | ".join(failed) + " (or pass "
                            "--drop_refused=true to leave these episodes out)")  # fmt: skip
    return labels, episodes, ds


def label_poses(cfg: LabelPosesConfig) -> LabelSummary:
    """Label the dataset and write the labelled copy at ``--output.root`` (see the module doc)."""
    from lerobot.datasets.dataset_tools import remove_feature

    from lerobot_ximitator.data.object_pose import add_object_pose

    t0 = time.perf_counter()
    root = resolve_root(cfg.output)
    report_dir = Path(cfg.report_dir) if cfg.report_dir else root.with_name(root.name + ".labels")
    labels, episodes, ds = label_dataset(cfg, report_dir)
    report = json.loads((report_dir / "report.json").read_text())
    sidecar = dataset_info(ds.meta.features, Path(ds.root))
    dropped = report["dropped_episodes"]
    with staged_dataset(root, cfg.overwrite) as tmp:
        kept, stripped = tmp.with_name(tmp.name + ".kept"), tmp.with_name(tmp.name + ".stripped")
        try:
            source = ds
            if dropped:
                source, labels = drop_episodes(ds, labels, dropped, kept, cfg.output.repo_id)
            if (
                OBJECT_POSE in ds.meta.features
            ):  # --replace_existing: LeRobot cannot drop and add a key in one pass
                source = remove_feature(source, OBJECT_POSE, output_dir=stripped, repo_id=cfg.output.repo_id)
            add_object_pose(source, labels, output_dir=tmp, repo_id=cfg.output.repo_id)
        finally:
            shutil.rmtree(kept, ignore_errors=True)
            shutil.rmtree(stripped, ignore_errors=True)
        if dropped:
            sidecar = without_episodes(sidecar, dropped)
        sidecar = {**sidecar, "labels": {"method": cfg.method, "source": {"repo_id": cfg.repo_id, "root": str(ds.root)},
                                         "report": str(report_dir), "dropped_episodes": dropped}}  # fmt: skip
        extra: dict[str, Any] = {}
        for rel in (CALIBRATION_FILE, MARKERS_FILE):
            src = Path(ds.root) / rel
            if src.is_file():
                extra[rel] = json.loads(src.read_text())
        write_dataset_metadata(tmp, sidecar, extra)
    return LabelSummary(root, report_dir, len(episodes) - len(dropped), len(labels), time.perf_counter() - t0,
                        report.get("errors_vs_existing"), dropped)  # fmt: skip
