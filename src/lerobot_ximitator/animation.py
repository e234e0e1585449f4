"""Animations of an episode: its point cloud over time, each object's pose as axes, the end-effector path.

Drawn once, here, for ``lerobot-ximitator-viz`` (a dataset episode) and the pose labeller's report
(the depth cloud with the labels).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_ximitator.pose import pose9d_to_matrix_np

AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


@dataclass
class EpisodeData:
    """One episode's arrays: clouds (T, P, 3), poses (T, 9n) or None, ee path (T, 3) or None, actions (T, Da)."""

    clouds: np.ndarray
    poses: np.ndarray | None
    ee_path: np.ndarray | None
    actions: np.ndarray | None
    title: str


def animate(
    data: EpisodeData,
    output: str | Path,
    stride: int = 2,
    fps: int = 10,
    axis_length: float = 0.1,
    frame_png: str | None = None,
    frame: int = 0,
) -> Path:
    """Write the animation of ``data`` to ``output`` (``.gif`` or ``.mp4``), every ``stride``-th frame at
    ``fps``, and frame ``frame`` as the still ``frame_png`` if given; returns the animation's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    out = Path(output)
    if out.suffix not in (".gif", ".mp4"):
        raise ValueError(f"the animation must end in .gif or .mp4, got {out.name!r}")
    if stride < 1 or fps < 1:
        raise ValueError("--stride and --fps must be >= 1")
    frames = list(range(0, len(data.clouds), stride))
    everything = data.clouds.reshape(-1, 3)
    lo, hi = everything.min(0), everything.max(0)
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")

    def draw(t: int) -> None:
        ax.cla()
        cloud = data.clouds[t]
        ax.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], s=2, c=cloud[:, 2], cmap="viridis", alpha=0.6)
        if data.poses is not None:
            for transform in pose9d_to_matrix_np(data.poses[t]):  # (n_objects, 4, 4)
                origin = transform[:3, 3]
                for k in range(3):
                    axis = transform[:3, k] * axis_length
                    ax.quiver(*origin, *axis, color=AXIS_COLORS[k], linewidth=2)
        if data.ee_path is not None:
            ax.plot(*data.ee_path[: t + 1].T, color="black", linewidth=1, label="end-effector path")
            if data.actions is not None and data.actions.shape[1] >= 3:
                motion = data.actions[t, :3]
                scale = 0.05 / max(float(np.linalg.norm(motion)), 1e-6)
                ax.quiver(
                    *data.ee_path[t],
                    *(motion * scale),
                    color="tab:orange",
                    linewidth=2,
                    label="action (direction)",
                )
            ax.legend(loc="upper left", fontsize=7)
        ax.set(
            xlim=(lo[0], hi[0]),
            ylim=(lo[1], hi[1]),
            zlim=(lo[2], hi[2]),
            xlabel="x (m)",
            ylabel="y (m)",
            zlabel="z (m)",
        )
        posed = "" if data.poses is not None else " (no observation.object_pose)"
        ax.set_title(f"{data.title}{posed}\nframe {t} / {len(data.clouds) - 1}", fontsize=9)

    out.parent.mkdir(parents=True, exist_ok=True)
    if frame_png:
        if not 0 <= frame < len(data.clouds):
            raise ValueError(f"--frame must be in [0, {len(data.clouds) - 1}], got {frame}")
        draw(frame)
        Path(frame_png).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(frame_png, dpi=110)
    animation = FuncAnimation(fig, draw, frames=frames, interval=1000 / fps)
    writer = PillowWriter(fps=fps) if out.suffix == ".gif" else FFMpegWriter(fps=fps)
    part = out.with_name(out.stem + ".part" + out.suffix)  # a killed run leaves no half-written file
    animation.save(str(part), writer=writer)
    part.replace(out)
    plt.close(fig)
    return out
