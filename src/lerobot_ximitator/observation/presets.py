"""The observation presets and the tables behind them (light: no mujoco import).

``--obs.preset=NAME`` / ``--env.obs.preset=NAME`` picks a complete set of values from :data:`PRESETS`;
:class:`~.config.ObservationConfig` fills every field left unset from it. The tables say what each
``state`` reads and which cameras each env family's models have.
"""

from __future__ import annotations

import math
from typing import Any

ADROIT_HAND_JOINTS: tuple[str, ...] = (
    "WRJ1", "WRJ0", "FFJ3", "FFJ2", "FFJ1", "FFJ0", "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0", "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)  # fmt: skip
"""The 24 wrist and finger joints of the Adroit hand, in model order (every Adroit task has them): DP3's
Adroit ``agent_pos`` (its ``obs[3:27]`` of door, ``obs[2:26]`` of hammer, ...), read here from ``qpos``."""

STATE_DIMS: dict[str, int] = {
    "tcp_fingers": 9,
    "hand_fingers": 9,
    "hand_gripper": 4,
    "adroit_hand": len(ADROIT_HAND_JOINTS),
    "fetch_gripper": 5,
}
STATE_ENV: dict[str, str] = {
    "tcp_fingers": "metaworld",
    "hand_fingers": "metaworld",
    "hand_gripper": "metaworld",
    "adroit_hand": "adroit",
    "fetch_gripper": "fetch",
}
"""The env family whose robot each ``state`` reads (its bodies, sites and joints exist only there)."""
STATE_NAMES: dict[str, list[str]] = {
    "tcp_fingers": [
        "tcp.x", "tcp.y", "tcp.z",
        "right_finger.x", "right_finger.y", "right_finger.z",
        "left_finger.x", "left_finger.y", "left_finger.z",
    ],
    "hand_fingers": [
        "hand.x", "hand.y", "hand.z",
        "right_finger.x", "right_finger.y", "right_finger.z",
        "left_finger.x", "left_finger.y", "left_finger.z",
    ],
    "hand_gripper": ["hand.x", "hand.y", "hand.z", "gripper_opening"],
    "adroit_hand": list(ADROIT_HAND_JOINTS),
    "fetch_gripper": ["grip.x", "grip.y", "grip.z", "right_finger", "left_finger"],
}  # fmt: skip

CROP_FRAMES: tuple[str, ...] = ("world", "camera")

METAWORLD_CAMERAS: tuple[str, ...] = (
    "topview",
    "corner",
    "corner2",
    "corner3",
    "behindGripper",
    "gripperPOV",
)
"""The cameras of every MetaWorld v3 model (metaworld 3.0.0, all 50 tasks; ``tests/test_cameras.py`` checks
the real models). ``corner``, ``corner2`` and ``corner3`` render upside down and are turned upright;
``behindGripper`` and ``gripperPOV`` ride on the hand."""
ADROIT_CAMERAS: tuple[str, ...] = ("fixed", "vil_camera", "view_1", "view_2", "view_3", "view_4", "view_5")
"""Cameras of the Adroit models (gymnasium-robotics 1.4.2): ``fixed`` and ``vil_camera`` in every task,
``view_1`` ... ``view_5`` in pen only (the builder raises for a camera its task's model lacks)."""
FETCH_CAMERAS: tuple[str, ...] = ("external_camera_0", "head_camera_rgb", "gripper_camera_rgb")
"""Cameras of the Fetch models (gymnasium-robotics 1.4.2): a fixed one facing the robot across the table,
and the robot's head and gripper cameras."""
ENV_CAMERAS: dict[str, tuple[str, ...]] = {
    "metaworld": METAWORLD_CAMERAS,
    "adroit": ADROIT_CAMERAS,
    "fetch": FETCH_CAMERAS,
}
IDENTITY_ROTATION: list[float] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def dp3_crop_rotation(x_angle_deg: float = 61.4, y_angle_deg: float = -7.0) -> list[float]:
    """DP3's MetaWorld point-cloud rotation ``Rx(a) @ Ry(b)``, row-major (9,).

    DP3 writes the two factors as ``Rx = [[1,0,0],[0,c,s],[0,-s,c]]`` and ``Ry = [[c,0,s],[0,1,0],[-s,0,c]]``
    and maps points ``p -> p @ (Rx @ Ry).T``, i.e. ``q = (Rx @ Ry) p`` for a column vector p. It applies
    this to camera-frame points (see :class:`ObservationConfig`, ``crop_frame``).
    """
    a, b = math.radians(x_angle_deg), math.radians(y_angle_deg)
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    rx = [[1.0, 0.0, 0.0], [0.0, ca, sa], [0.0, -sa, ca]]
    ry = [[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]]
    return [sum(rx[i][k] * ry[k][j] for k in range(3)) for i in range(3) for j in range(3)]


_DEFAULT_PRESET: dict[str, Any] = {
    "image_height": 128,
    "image_width": 128,
    "camera_name": "corner2",
    "camera_pos": [0.75, 0.075, 0.7],
    # MetaWorld's own vis.map values (MuJoCo's defaults): setting them changes nothing.
    "znear": 0.01,
    "zfar": 50.0,
    "num_points": 512,
    "use_rgb": False,
    "crop_frame": "world",
    "crop_rotation": list(IDENTITY_ROTATION),
    "crop_min": [-0.55, 0.25, -0.01],
    "crop_max": [0.55, 1.05, 0.6],
    "crop_pixel_offset": 0.0,
    "fps_bucket_height": 5,
    "state": "tcp_fingers",
    "goal_points": 0,
    "goal_markers_at_target": False,
    # No extra RGB cameras: one image (`pixels` -> observation.image) from camera_name.
    "cameras": [],
    # A point cloud, not an RGB-D camera's depth image.
    "depth": False,
}

_DP3_EXACT_PRESET: dict[str, Any] = {
    **_DEFAULT_PRESET,
    # DP3 renders right after MetaWorld's step, which has just written the goal sites' positions: its
    # goal markers are where the env's goal is.
    "goal_markers_at_target": True,
    # DP3 (YanjieZe/3D-Diffusion-Policy, env/metaworld/metaworld_wrapper.py): corner2 moved to
    # (0.6, 0.295, 0.8) (its older, commented-out value is the (0.75, 0.075, 0.7) of our default),
    # model.vis.map.znear/zfar = 0.1/1.5, 128x128 depth.
    "camera_pos": [0.6, 0.295, 0.8],
    "znear": 0.1,
    "zfar": 1.5,
    # DP3's points are corner2 camera-frame points (its point-cloud generator applies no camera
    # translation and only a 180-degree flip about x, which turns OpenCV's camera axes into MuJoCo's),
    # rotated by Rx(61.4) @ Ry(-7) and cropped to this box. We apply the same rotation to our
    # camera-frame points for the crop test only; the returned points stay in the world frame.
    "crop_frame": "camera",
    "crop_rotation": dp3_crop_rotation(),
    "crop_min": [-0.5, -1.5, -0.795],
    "crop_max": [1.0, -0.4, 100.0],
    # DP3 unprojects with the principal point at (W/2, H/2), half a pixel off the pixel-centre
    # convention, and its box was tuned on those points: z_min lies within 1 cm of the table plane in
    # that frame, so the half pixel decides whether the table top is kept (7% of the kept pixels are
    # table top with it, 63% without). The crop test reproduces it; returned points use pixel centres.
    "crop_pixel_offset": 0.5,
    # DP3's agent_pos: env.get_endeff_pos() (the `hand` body) + right and left finger sites.
    "state": "hand_fingers",
}

# The fix of DP3's "target missing": the 6-19 goal-marker pixels get up to 16 of the points (plain FPS: 0-2).
_DP3_PRESET: dict[str, Any] = {**_DP3_EXACT_PRESET, "goal_points": 16}

_ADROIT_PRESET: dict[str, Any] = {
    **_DEFAULT_PRESET,
    # The Adroit models' own camera behind the hand, 1.2 m up, that sees the whole table (the models'
    # `fixed` camera cuts the door's frame off); DP3 adds a camera of its own to the XML instead.
    "camera_name": "vil_camera",
    "camera_pos": [],
    # The table top is the plane z = 0: the box starts 5 mm above it, so the points are the hand, the
    # arm, the objects, the door and the nail board, not the table.
    "crop_min": [-0.6, -0.6, 0.005],
    "crop_max": [0.6, 0.6, 0.9],
    "state": "adroit_hand",
}

_FETCH_PRESET: dict[str, Any] = {
    **_DEFAULT_PRESET,
    # The fixed camera across the table from the robot, looking at the workspace.
    "camera_name": "external_camera_0",
    "camera_pos": [],
    # Above the table top (z = 0.4) over the area where Fetch draws objects and goals; the goal
    # marker (target0, a 2 cm sphere) is drawn at the goal as Fetch's own renders do, and up to 16
    # points are kept for its pixels so the policy sees where the object must go.
    "crop_min": [1.0, 0.35, 0.405],
    "crop_max": [1.7, 1.15, 1.1],
    "state": "fetch_gripper",
    "goal_points": 16,
}

PRESETS: dict[str, dict[str, Any]] = {
    "default": _DEFAULT_PRESET,
    "dp3": _DP3_PRESET,
    "dp3_exact": _DP3_EXACT_PRESET,
    "adroit": _ADROIT_PRESET,
    "fetch": _FETCH_PRESET,
}
"""Complete observation settings by preset name (``--obs.preset=NAME``)."""
