"""Settings of the shared observation builder, for MetaWorld, Adroit and Fetch (light: no mujoco import).

The same :class:`ObservationConfig` is a field of the recorder's config (``--obs.*``) and of the
``x_metaworld`` EnvConfig (``--env.obs.*``): record and evaluate with the same values, or the policy
sees something at test time that it never saw in training. The recorder writes the resolved values
(:meth:`ObservationConfig.to_dict`) to the dataset's sidecar ``meta/x_metaworld.json`` (key ``"obs"``).

Presets. ``--obs.preset=NAME`` picks a complete set of values (:data:`PRESETS`); every other field left
unset (None) takes the preset's value, and a field given explicitly overrides the preset. So
``--obs.preset=dp3 --obs.num_points=1024`` is DP3's set-up with 1024 points. The presets:

* ``default``: this package's original settings (unchanged, so older recordings stay comparable):
  corner2 at (0.75, 0.075, 0.7), a world-frame box crop, ``tcp_fingers`` state, no point reservation.
* ``dp3``: DP3's MetaWorld set-up (camera corner2 at (0.6, 0.295, 0.8), ``vis.map`` near/far 0.1/1.5,
  DP3's rotated crop box, ``hand_fingers`` state, 512 points, goal markers drawn where MetaWorld's own
  renders draw them) with the goal kept visible: up to 16 of the 512 points are reserved for the
  visible pixels of the goal markers.
* ``dp3_exact``: ``dp3`` with plain farthest point sampling (``goal_points=0``), i.e. DP3's own sampling,
  in which the goal marker of reach/push gets 0-2 of the 512 points (docs/metaworld.md).
* ``adroit``: the Adroit hand tasks (``--env.type=x_adroit``): camera ``vil_camera``, the box over the table
  without its top, the 24 hand joints as state (DP3's).
* ``fetch``: the Fetch tasks (``--env.type=x_fetch``): camera ``external_camera_0``, the box over the table
  without its top, gripper position + finger joints as state, 16 points kept for the goal marker.

The ``state`` decides the env family (:data:`STATE_ENV`): cameras are checked against that family's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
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


@dataclass
class ObservationConfig:
    """What one observation contains and how it is computed.

    Every field except ``preset`` may be left None: it then takes the value of the preset (see the module
    docstring and :data:`PRESETS`). After construction every field holds a concrete value.

    Attributes:
        preset: name of the base settings, one of :data:`PRESETS` (MetaWorld: ``default``, ``dp3``,
            ``dp3_exact``; ``adroit``; ``fetch``).
        image_height, image_width: size of the RGB image and of the depth image the points come from.
        camera_name: MuJoCo camera of the point cloud (its depth image) and, without ``cameras``, of the
            one RGB image ``pixels``. ``corner``/``corner2``/``corner3`` images come out rotated by 180
            degrees and are flipped back (both axes) before they are returned.
        camera_pos: world position (m) written to ``model.cam_pos`` of that camera before rendering, or
            ``[]`` to keep the model's (corner2: (1.3, -0.2, 1.1), far away: the table fills a small part
            of the image). ``default``: (0.75, 0.075, 0.7); ``dp3``: DP3's (0.6, 0.295, 0.8).
        znear, zfar: clipping planes written to ``model.vis.map`` before the renderer is made, in units of
            the model's extent (MuJoCo's convention; MetaWorld's extent is 2.26 m). Geometry nearer than
            ``znear * extent`` or farther than ``zfar * extent`` is not drawn. ``default``: MetaWorld's
            own 0.01 / 50; ``dp3``: DP3's 0.1 / 1.5 (0.23 m / 3.4 m).
        num_points: P, rows of ``point_cloud`` after cropping and sampling.
        use_rgb: if True ``point_cloud`` is (P, 6) = xyz + rgb in [0, 1], else (P, 3) xyz.
        crop_frame: frame of the crop test. ``world``: ``q = R p_world``; ``camera``: ``q = R p_cam`` with
            ``p_cam`` the point in the camera's own frame (MuJoCo convention: x right, y up, looking along
            -z, origin at the camera). R is ``crop_rotation``. The returned points are always world-frame.
        crop_rotation: R, 9 values row-major (a rotation matrix; identity = an axis-aligned box).
        crop_min, crop_max: the box, in the crop frame (m); points whose ``q`` is outside are dropped.
            ``default`` (world, identity R): the table top (z = 0) inside the retaining walls and
            everything up to 0.6 m above it. ``dp3``: DP3's box in its rotated camera frame, which keeps
            the objects, the gripper and walls but little of the table top.
        crop_pixel_offset: for the crop test only, unproject pixel (u, v) with the principal point moved
            by this many pixels from the image centre ((W-1)/2, (H-1)/2), on both axes. ``dp3``: 0.5, i.e.
            DP3's (W/2, H/2), on which its box was tuned. The returned points always use pixel centres.
        fps_bucket_height: ``h`` of ``fpsample.bucket_fps_kdline_sampling`` (bucket size 2**h).
        state: ``agent_pos`` definition:
            ``tcp_fingers`` (9): MetaWorld's ``tcp_center`` (the midpoint of the two finger sites), right
            finger, left finger positions. Not DP3's state: DP3 starts with the hand body.
            ``hand_fingers`` (9): ``hand`` body position (MetaWorld's ``get_endeff_pos()``), right finger,
            left finger positions: DP3's MetaWorld ``agent_pos``.
            ``hand_gripper`` (4): hand xyz + gripper opening in [0, 1], i.e. MetaWorld's ``obs[:4]`` as
            LeRobot's metaworld env uses.
            ``adroit_hand`` (24): the Adroit hand's wrist and finger joint positions
            (:data:`ADROIT_HAND_JOINTS`), DP3's Adroit ``agent_pos`` (the arm's joints are left out, as there).
            ``fetch_gripper`` (5): Fetch's grip site position and its two finger joints (Fetch's ``obs[0:3]``
            and ``obs[9:11]``).
        goal_points: at most this many of the P points are reserved for the visible pixels of the task's
            goal markers (MetaWorld's goal sites, spheres 0.5-2 cm in radius, 6-19 pixels at 128x128);
            the other points are sampled from the rest of the crop. 0: plain FPS over the crop. Must be
            below ``num_points``.
        goal_markers_at_target: draw MetaWorld's goal sites at the task's goal (``env._target_pos``; an
            unused marker parked at (10, 10, 10) stays parked) instead of where ``mj_forward`` recomputes
            them from the model. MetaWorld's own ``step`` writes them likewise before anything renders,
            so this is what DP3 saw (except in pick-out-of-hole, whose MetaWorld list draws the goal on
            the object's start). Changes the images of 6 of the 50 tasks (measured at reset and one step,
            seed 1): assembly, disassemble (a small marker at the peg top), door-lock, door-unlock,
            faucet-close (unused marker hidden) and sweep (marker moved from the world origin to the goal).
        cameras: RGB cameras of the observation, for image policies (multi-view ACT). ``[]`` (every
            preset; also what None resolves to): one image, ``pixels`` (H, W, 3) from ``camera_name``,
            recorded as ``observation.image``. Otherwise ``pixels`` is a dict ``{camera: (H, W, 3)}``
            in this order, each camera upright at ``image_height`` x ``image_width``, recorded as
            ``observation.images.<camera>``. The point cloud still comes from ``camera_name`` alone
            (which need not be listed), and ``camera_pos`` moves ``camera_name`` alone (so a listed
            ``camera_name`` shows the moved view). Names from :data:`METAWORLD_CAMERAS`, no repeats. CLI:
            ``--obs.cameras='[corner2,gripperPOV]'`` or ``--obs.cameras=corner2,gripperPOV``
            (a string is split at commas).
    """

    preset: str = "default"
    image_height: int | None = None
    image_width: int | None = None
    camera_name: str | None = None
    camera_pos: list[float] | None = None
    znear: float | None = None
    zfar: float | None = None
    num_points: int | None = None
    use_rgb: bool | None = None
    crop_frame: str | None = None
    crop_rotation: list[float] | None = None
    crop_min: list[float] | None = None
    crop_max: list[float] | None = None
    crop_pixel_offset: float | None = None
    fps_bucket_height: int | None = None
    state: str | None = None
    goal_points: int | None = None
    goal_markers_at_target: bool | None = None
    # RGB cameras, one observation.images.<camera> each: [corner2,gripperPOV] or corner2,gripperPOV
    # (a string is split at commas, as LeRobot's multi-camera envs do). Unset: one observation.image.
    cameras: list[str] | str | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(
                f"Unknown observation preset {self.preset!r}; choose one of {sorted(PRESETS)} "
                "(e.g. --obs.preset=dp3 or --env.obs.preset=dp3)."
            )
        base = PRESETS[self.preset]
        for name, value in base.items():
            if getattr(self, name) is None:
                # Copy lists: a config must never share (and mutate) the preset table's lists.
                setattr(self, name, list(value) if isinstance(value, list) else value)
        for name in ("camera_pos", "crop_rotation", "crop_min", "crop_max"):
            value = getattr(self, name)
            if isinstance(value, tuple):
                setattr(self, name, list(value))
        self.cameras = _camera_list(self.cameras)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError, saying what is wrong and how to fix it, on inconsistent settings."""
        if self.preset not in PRESETS:
            raise ValueError(f"Unknown observation preset {self.preset!r}; choose one of {sorted(PRESETS)}.")
        if self.image_height < 8 or self.image_width < 8:
            raise ValueError(f"image size must be >= 8x8, got {self.image_height}x{self.image_width}")
        if self.num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {self.num_points}")
        if self.state not in STATE_DIMS:
            raise ValueError(f"state must be one of {sorted(STATE_DIMS)}, got {self.state!r}")
        if len(self.crop_min) != 3 or len(self.crop_max) != 3:
            raise ValueError(
                "crop_min and crop_max must have 3 values (x, y, z in metres, in the crop frame)"
            )
        if any(lo >= hi for lo, hi in zip(self.crop_min, self.crop_max, strict=True)):
            raise ValueError(f"crop_min {self.crop_min} must be below crop_max {self.crop_max} on every axis")
        if self.crop_frame not in CROP_FRAMES:
            raise ValueError(f"crop_frame must be one of {list(CROP_FRAMES)}, got {self.crop_frame!r}")
        _check_rotation(self.crop_rotation)
        if len(self.camera_pos) not in (0, 3):
            raise ValueError(
                f"camera_pos must have 3 values (metres), or be [] to keep the model's, got {self.camera_pos}"
            )
        if not (math.isfinite(self.znear) and math.isfinite(self.zfar)) or not 0 < self.znear < self.zfar:
            raise ValueError(
                f"need 0 < znear < zfar (units of the model extent, like MuJoCo's vis.map), got "
                f"znear={self.znear}, zfar={self.zfar}"
            )
        if not math.isfinite(self.crop_pixel_offset) or abs(self.crop_pixel_offset) > 1.0:
            raise ValueError(f"crop_pixel_offset must be in [-1, 1] pixels, got {self.crop_pixel_offset}")
        if not 1 <= self.fps_bucket_height <= 16:
            raise ValueError(f"fps_bucket_height must be in [1, 16], got {self.fps_bucket_height}")
        if not 0 <= self.goal_points < self.num_points:
            raise ValueError(
                f"goal_points must be in [0, num_points) = [0, {self.num_points}), got {self.goal_points}: "
                "it is how many of the num_points points are reserved for the goal markers"
            )
        _check_cameras(self.cameras, self.env_family)
        family_cameras = ENV_CAMERAS[self.env_family]
        if self.camera_name not in family_cameras:
            raise ValueError(
                f"camera_name {self.camera_name!r} is not a camera of the {self.env_family} models (state "
                f"{self.state!r} is a {self.env_family} robot's); cameras: {list(family_cameras)}"
            )

    @property
    def env_family(self) -> str:
        """The env family these settings are for (``metaworld``, ``adroit``, ``fetch``), given by ``state``."""
        return STATE_ENV[self.state]

    @property
    def point_dim(self) -> int:
        """Columns of ``point_cloud``: 6 with rgb, else 3."""
        return 6 if self.use_rgb else 3

    @property
    def state_dim(self) -> int:
        """Length D of ``agent_pos``."""
        return STATE_DIMS[self.state]

    @property
    def state_names(self) -> list[str]:
        """Names of the ``agent_pos`` dimensions (dataset feature metadata)."""
        return list(STATE_NAMES[self.state])

    @property
    def point_names(self) -> list[str]:
        """Names of the two ``point_cloud`` axes (dataset feature metadata)."""
        return ["point", "xyzrgb" if self.use_rgb else "xyz"]

    def to_dict(self) -> dict[str, Any]:
        """The resolved settings, JSON-serialisable: every field that changes what a policy sees.

        ``preset`` is left out on purpose: two configs that resolve to the same values give the same
        observations, whatever preset they started from, and compare equal here. (The recorder's sidecar
        stores the preset name separately, as ``"obs_preset"``.)
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "preset":
                continue
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, list | tuple) else value
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ObservationConfig:
        """Rebuild a config from :meth:`to_dict` output (e.g. a dataset sidecar's ``"obs"``).

        Keys missing from ``values`` take the ``default`` preset's values: sidecars written before a field
        existed were recorded with exactly that value. Unknown keys raise ValueError.
        """
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"Unknown observation settings {unknown}; known: {sorted(names)}")
        return cls(**values)


def _camera_list(value: Any) -> Any:
    """``cameras`` as given (None, a comma string, a list or tuple) -> a list of stripped names.

    Anything else is returned unchanged, for :func:`_check_cameras` to reject.
    """
    if value is None:
        return []
    if isinstance(value, str):
        return [name.strip() for name in value.split(",") if name.strip()]
    if isinstance(value, list | tuple):
        return [name.strip() if isinstance(name, str) else name for name in value]
    return value


def _check_cameras(cameras: Any, family: str = "metaworld") -> None:
    """ValueError unless ``cameras`` is a list of distinct camera names of the ``family`` models."""
    example = "e.g. --obs.cameras='[corner2,gripperPOV]' or --obs.cameras=corner2,gripperPOV"
    if not isinstance(cameras, list) or not all(isinstance(c, str) for c in cameras):
        raise ValueError(f"cameras must be a list of camera names ({example}), got {cameras!r}")
    known = ENV_CAMERAS[family]
    unknown = [c for c in cameras if c not in known]
    if unknown:
        label = "MetaWorld v3" if family == "metaworld" else family.capitalize()
        raise ValueError(
            f"Unknown camera(s) {unknown} in cameras; {label} cameras: {list(known)} ({example})"
        )
    repeated = sorted({c for c in cameras if cameras.count(c) > 1})
    if repeated:
        raise ValueError(f"cameras lists {repeated} more than once; give each camera once, got {cameras}")


def _check_rotation(rot: list[float]) -> None:
    """ValueError unless ``rot`` is 9 finite numbers forming a proper rotation matrix (row-major)."""
    if len(rot) != 9 or not all(math.isfinite(float(v)) for v in rot):
        raise ValueError(f"crop_rotation must be 9 finite numbers (a 3x3 rotation, row-major), got {rot}")
    m = [[float(rot[3 * i + j]) for j in range(3)] for i in range(3)]
    for i in range(3):
        for j in range(3):
            dot = sum(m[i][k] * m[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                raise ValueError(
                    f"crop_rotation {rot} is not a rotation (rows must be orthonormal: R R^T = I); "
                    "give R row-major, e.g. [1,0,0,0,1,0,0,0,1] for none"
                )
    det = (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )
    if det < 0:
        raise ValueError(f"crop_rotation {rot} is a reflection (det = {det:.3f}); it must have det = +1")
