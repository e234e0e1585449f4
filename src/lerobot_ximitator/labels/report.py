"""What the labeller reports: errors against poses the dataset already had, and each episode's plot."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.labels.markers import MarkerObservation
from lerobot_ximitator.labels.tracking import TrackQuality
from lerobot_ximitator.pose import pose9d_from_matrix_np, pose9d_to_matrix_np, transform_errors_np


@dataclass
class EpisodeLabels:
    """One episode's labels: poses (T, n, 4, 4) and, per object, its report entry."""

    episode: int
    poses: np.ndarray
    objects: list[dict[str, Any]]
    error: str | None = None


@dataclass
class LabelSummary:
    root: Path | None
    report_dir: Path
    episodes: int
    frames: int
    wall_s: float
    errors_vs_existing: dict[str, float] | None = None
    dropped_episodes: list[int] = field(default_factory=list)

    def format(self) -> str:
        lines = [f"Labelled {self.episodes} episodes, {self.frames} frames in {self.wall_s:.1f} s -> {self.root}",
                 f"  report: {self.report_dir}"]  # fmt: skip
        if self.dropped_episodes:
            lines.append(f"  left out (gaps too long, --drop_refused): episodes {self.dropped_episodes}")
        if self.errors_vs_existing:
            e = self.errors_vs_existing
            lines.append(f"  against the poses replaced: median {e['median_mm']:.1f} mm / {e['median_deg']:.2f} deg, "
                         f"p90 {e['p90_mm']:.1f} mm / {e['p90_deg']:.2f} deg")  # fmt: skip
        return "\n".join(lines)


def quality_dict(q: TrackQuality | MarkerObservation | None, reason: str = "") -> dict[str, Any]:
    if isinstance(q, TrackQuality):
        return {"ok": q.ok, "reason": q.reason, "inliers": q.inliers, "support": round(q.support, 4),
                "coverage": round(q.coverage, 4), "rmse_mm": round(q.rmse_m * 1000, 3) if np.isfinite(q.rmse_m) else None,
                "step_mm": round(q.step_m * 1000, 3), "step_deg": round(q.step_deg, 3), **q.extra}  # fmt: skip
    if isinstance(q, MarkerObservation):
        return {"ok": True, "reprojection_px": round(q.reprojection_px, 4), "side_px": round(q.side_px, 2),
                "cameras": q.cameras}  # fmt: skip
    return {"ok": False, "reason": reason}


def error_summary(labels: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Median / p90 / max translation (mm) and rotation (deg) errors of (N, 9n) labels against (N, 9n) poses."""
    trans, rot = transform_errors_np(pose9d_to_matrix_np(labels), pose9d_to_matrix_np(truth))
    return summary_of(np.stack([trans.reshape(-1) * 1000.0, rot.reshape(-1)], axis=1))


def plot_episode(labels: EpisodeLabels, path: Path) -> None:
    """Quality over the episode, one row per object, flagged frames shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(labels.objects)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.4 * n), squeeze=False)
    for k, (ax, obj) in enumerate(zip(axes[:, 0], labels.objects, strict=True)):
        q = obj["quality"]
        for key, style in (("rmse_mm", "tab:blue"), ("reprojection_px", "tab:purple")):
            values = [np.nan if e.get(key) is None else e[key] for e in q]
            if not np.isnan(values).all():
                ax.plot(values, color=style, label=key)
        for key, style in (("coverage", "tab:green"), ("support", "tab:orange")):
            values = [e.get(key, np.nan) for e in q]
            if not np.isnan(values).all():
                ax.plot(values, color=style, label=key)
        for f in obj["flagged"]:
            ax.axvspan(f["frame"] - 0.5, f["frame"] + 0.5, color="red", alpha=0.2, lw=0)
        ax.set(title=f"episode {labels.episode}, object {k}: {obj['measured']}/{obj['frames']} measured "
                     f"(red: flagged)", xlabel="frame")  # fmt: skip
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def errors_per_frame(labels: np.ndarray, truth: np.ndarray, frames: range) -> np.ndarray:
    """(T * n, 2): per frame of ``frames`` and object (object-major, as the report lists them), error in mm and deg."""
    trans, rot = transform_errors_np(pose9d_to_matrix_np(labels[frames.start : frames.stop]),
                                     pose9d_to_matrix_np(truth[frames.start : frames.stop]))  # fmt: skip
    return np.stack([trans.T.reshape(-1) * 1000.0, rot.T.reshape(-1)], axis=1)


def summary_of(errors: np.ndarray) -> dict[str, float]:
    mm, deg = errors[:, 0], errors[:, 1]
    return {"median_mm": float(np.median(mm)), "p90_mm": float(np.percentile(mm, 90)), "max_mm": float(mm.max()),
            "median_deg": float(np.median(deg)), "p90_deg": float(np.percentile(deg, 90)), "max_deg": float(deg.max()),
            "frames": int(len(mm))}  # fmt: skip


def animate_episode(labeller: Any, result: EpisodeLabels, path: Path) -> None:
    """The episode's depth cloud with the labels' axes drawn on it (lerobot-ximitator-viz's animation), for
    ``--animate=true``; ``labeller`` is the :class:`~.label.PoseLabeller` that labelled it."""
    from lerobot_ximitator.animation import EpisodeData, animate
    from lerobot_ximitator.labels.label import IMAGES
    from lerobot_ximitator.observation.depth import DEPTH_SUFFIX

    if labeller.maker is None:
        return  # marker labels of a dataset without depth: nothing to draw the cloud from
    clouds = []
    for index in labeller.episode_range(result.episode):
        item = labeller.ds[index]
        clouds.append(
            labeller.maker.make(
                {c: item[f"{IMAGES}.{c}{DEPTH_SUFFIX}"].numpy() for c in labeller.depth_cameras}
            )
        )
    poses = pose9d_from_matrix_np(result.poses[..., :3, :3], result.poses[..., :3, 3]).reshape(
        len(clouds), -1
    )
    title = f"episode {result.episode}: labels"
    animate(
        EpisodeData(np.stack(clouds)[..., :3], poses, None, None, title), path, stride=2, axis_length=0.05
    )
