"""Settings of the shared observation builder, for MetaWorld, Adroit and Fetch (light: no mujoco import).

The same :class:`ObservationConfig` is a field of the recorder's config (``--obs.*``) and of the
``x_metaworld`` EnvConfig (``--env.obs.*``): record and evaluate with the same values, or the policy
sees something at test time that it never saw in training. The recorder writes the resolved values
(:meth:`ObservationConfig.to_dict`) to the dataset's sidecar (``meta/ximitator.json``, key ``"obs"``).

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

from lerobot_ximitator.observation.presets import (
    CROP_FRAMES,
    ENV_CAMERAS,
    PRESETS,
    STATE_DIMS,
    STATE_ENV,
    STATE_NAMES,
)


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
        depth: observe as an RGB-D camera does, instead of giving a point cloud: ``camera_name``'s depth
            image as uint16 millimetres (H, W, 1) (LeRobot's ``<camera>_depth`` of a RealSense with
            ``use_depth=True``; 0 where nothing lies within 65.5 m), upright and registered pixel for
            pixel to that camera's colour image, which is then always ``observation.images.<camera_name>``
            (``cameras`` defaults to ``[camera_name]`` and must list it). No ``point_cloud``: a policy
            makes it from the depth with its calibration (docs/rgbd.md). The crop and sampling fields
            above still say how (the recorder writes them, with the camera's calibration, to the sidecar).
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
    depth: bool | None = None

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
        if self.depth and self.cameras == []:
            self.cameras = [
                self.camera_name
            ]  # the colour image registered to the depth, named as LeRobot does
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
        if self.depth and self.camera_name not in self.cameras:
            raise ValueError(
                f"depth=true records camera_name {self.camera_name!r}'s depth next to its colour image: list it in "
                f"cameras (got {self.cameras}), e.g. --obs.cameras='[{self.camera_name}]'"
            )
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
