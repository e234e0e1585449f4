"""The one MetaWorld observation builder, shared by the recorder and the ``x_metaworld`` eval env.

A policy must see at test time exactly what it saw in training, so both the demo recorder
(:mod:`lerobot_ximitator.data.recorder`) and the eval env (:mod:`lerobot_ximitator.envs.x_metaworld`)
build the underlying MetaWorld env with :func:`make_metaworld_env`, seed it with
:func:`reset_metaworld_env`, and turn its state into an observation with
:meth:`ObservationBuilder.build`:

* ``pixels``      uint8 (H, W, 3): RGB from ``config.camera_name``, upright; with ``config.cameras`` a dict
  ``{camera: uint8 (H, W, 3)}`` of those cameras instead (each upright; same render size);
* ``point_cloud`` float32 (P, 3) or (P, 6): world-frame xyz (+ rgb in [0, 1]) from the depth image of the
  same camera and the same render pass, cropped to the box ``config.crop_min/crop_max`` (tested in the crop
  frame, see :class:`~.observation_config.ObservationConfig`) and reduced to P points by farthest point
  sampling (padded by repetition if fewer survive the crop), with up to ``config.goal_points`` of them
  reserved for the visible pixels of the task's goal markers;
* ``agent_pos``   float32 (D,): robot state, see :class:`~.observation_config.ObservationConfig.state`;
* ``object_pose`` float32 (9n,): ground-truth poses ``[t(3), R[:,0], R[:,1]]`` of the task's target
  objects (:data:`~.tasks.TASK_TARGETS`) in the world frame. The recorder stores it; the eval env
  puts it in ``info`` only, never in the observation.

Everything is a deterministic function of the MuJoCo state (FPS starts at a fixed index).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import atexit  # noqa: E402
import contextlib  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
import weakref  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

import fpsample  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_ximitator.envs.observation_config import ADROIT_HAND_JOINTS, ObservationConfig  # noqa: E402
from lerobot_ximitator.envs.tasks import TASK_TARGETS, TargetSpec, check_task  # noqa: E402
from lerobot_ximitator.pose import POSE_DIM, pose9d_from_matrix_np  # noqa: E402

_NO_MAX_PATH = 10**9
"""MetaWorld raises once ``curr_path_length`` reaches ``max_path_length``; our envs keep their own cap."""

_FLIPPED_CAMERAS = frozenset({"corner", "corner2", "corner3"})
"""Cameras whose MetaWorld renders are rotated by 180 degrees (flipped on both image axes).

Checked by eye on renders of every camera: the three corner cameras show the table legs above the
table top and the floor above the robot; ``topview`` (robot at the bottom of the image, the far side of
the table at the top), ``behindGripper`` (the arm enters from the top) and the hand-mounted
``gripperPOV`` come out as they are meant to be seen. LeRobot's metaworld env flips ``corner2`` only,
the one camera it uses."""

_LIVE_BUILDERS: weakref.WeakSet[ObservationBuilder] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_live_builders() -> None:
    # Free EGL contexts before interpreter teardown; freeing them from __del__ at exit raises EGLError.
    for builder in list(_LIVE_BUILDERS):
        with contextlib.suppress(Exception):
            builder.close()


def _track(builder: ObservationBuilder) -> None:
    global _ATEXIT_REGISTERED
    _LIVE_BUILDERS.add(builder)
    if not _ATEXIT_REGISTERED:
        # Registered after mujoco.egl's own atexit(eglTerminate) (made with the first context), so
        # it runs before it: atexit is last-in, first-out.
        atexit.register(_close_live_builders)
        _ATEXIT_REGISTERED = True


# --------------------------------------------------------------------------------------
# MetaWorld env construction and seeding
# --------------------------------------------------------------------------------------


def make_metaworld_env(task: str) -> Any:
    """Build the raw MetaWorld v3 env of ``task`` (goal observable, as the scripted experts need).

    Construction is deterministic and leaves NumPy's global RNG untouched. Object positions are
    randomised at every reset from the env's own seeded RNG (see :func:`reset_metaworld_env`).
    Returns a ``metaworld.sawyer_xyz_env.SawyerXYZEnv``.
    """
    name = check_task(task)
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-goal-observable"](seed=0)
    env._freeze_rand_vec = False  # new object/goal positions at each reset ...
    env.seeded_rand_vec = True  # ... drawn from env.np_random, so reset(seed) controls them
    env.max_path_length = _NO_MAX_PATH
    return env


def reset_metaworld_env(env: Any, seed: int | None) -> np.ndarray:
    """Reset a :func:`make_metaworld_env` env; with a seed, the initial state is a function of it.

    Returns the raw 39-d MetaWorld observation (float64), which the scripted experts consume.
    """
    if seed is not None:
        env.seed(int(seed))
    obs, _ = env.reset()
    return obs


# --------------------------------------------------------------------------------------
# Geometry helpers (pure numpy, used by the builder and by tests)
# --------------------------------------------------------------------------------------


def camera_focal_px(fovy_deg: float, height: int) -> float:
    """Focal length in pixels of a MuJoCo camera: ``f = 0.5 * H / tan(fovy / 2)`` (square pixels)."""
    return 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)


def pixel_rays(height: int, width: int, fovy_deg: float, offset_px: float = 0.0) -> np.ndarray:
    """Camera-frame points at unit depth for every pixel, row-major: (H*W, 3) float64.

    MuJoCo cameras look along -z with y up; image row v grows downwards, so
    ``p_cam = [(u - cx) z / f, -(v - cy) z / f, -z]`` with ``cx = (W-1)/2, cy = (H-1)/2`` (pixel centres).
    ``offset_px`` moves the principal point by that many pixels on both axes (0.5: DP3's ``(W/2, H/2)``).
    """
    f = camera_focal_px(fovy_deg, height)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy = (width - 1) / 2.0 + offset_px, (height - 1) / 2.0 + offset_px
    rays = np.stack([(u - cx) / f, -(v - cy) / f, -np.ones_like(u)], axis=-1)
    return rays.reshape(-1, 3)


def depth_to_world_points(
    depth: np.ndarray, rays: np.ndarray, cam_xpos: np.ndarray, cam_xmat: np.ndarray
) -> np.ndarray:
    """Unproject a metric depth image (H, W) to world-frame points (H*W, 3) float64.

    ``rays`` comes from :func:`pixel_rays`; ``cam_xpos`` (3,) and ``cam_xmat`` (9,) or (3, 3) are the
    camera's world pose from ``data.cam_xpos`` / ``data.cam_xmat``:
    ``p_world = p_cam @ R.T + t``.
    """
    p_cam = rays * depth.reshape(-1, 1).astype(np.float64)
    return p_cam @ np.asarray(cam_xmat, dtype=np.float64).reshape(3, 3).T + np.asarray(cam_xpos, np.float64)


def crop_mask(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, rotation: np.ndarray | None = None
) -> np.ndarray:
    """Boolean (N,) mask of the points (N, >=3) inside the box ``lo <= q <= hi``, ``q = R xyz``.

    ``rotation`` R (3, 3) turns the points into the crop frame first (an oriented box); None = identity.
    """
    xyz = points[:, :3]
    if rotation is not None:
        xyz = xyz @ np.asarray(rotation, dtype=np.float64).T
    return np.all((xyz >= lo) & (xyz <= hi), axis=1)


def sample_indices(xyz: np.ndarray, num_points: int, bucket_height: int = 5) -> np.ndarray:
    """Indices (num_points,) int64 into the N points ``xyz`` (N, >=3) that :func:`sample_points` keeps.

    N > P: farthest point sampling on xyz (``fpsample.bucket_fps_kdline_sampling``, start index 0).
    N <= P: every index, repeated cyclically to fill P. N == 0: an empty array (the caller pads).
    """
    n = xyz.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if n <= num_points:
        return np.resize(np.arange(n, dtype=np.int64), num_points)
    pts = np.ascontiguousarray(xyz[:, :3], dtype=np.float32)
    # fpsample needs 2**h <= N; small sets (e.g. the ~20 goal-marker points) get a shallower tree.
    h = min(bucket_height, max(1, int(np.log2(n))))
    idx = fpsample.bucket_fps_kdline_sampling(pts, num_points, h=h, start_idx=0)
    return np.asarray(idx, dtype=np.int64)


def sample_points(points: np.ndarray, num_points: int, bucket_height: int = 5) -> np.ndarray:
    """Reduce (N, C) points to exactly (num_points, C), deterministically.

    N > P: farthest point sampling on xyz (``fpsample.bucket_fps_kdline_sampling``, start index 0).
    N <= P: all points, then repeated cyclically to fill P rows. N == 0: P rows of zeros.
    """
    if points.shape[0] == 0:
        return np.zeros((num_points, points.shape[1]), dtype=points.dtype)
    return points[sample_indices(points, num_points, bucket_height)]


def sample_with_reserve(
    xyz: np.ndarray, reserved: np.ndarray, num_points: int, num_reserved: int, bucket_height: int = 5
) -> np.ndarray:
    """Indices (num_points,) int64 into the N points ``xyz`` (N, >=3), keeping some of the ``reserved`` ones.

    ``reserved`` is a boolean (N,) mask (e.g. the goal-marker pixels). With N <= P every point is kept
    (repeated cyclically, as :func:`sample_indices`). Otherwise ``k = min(num_reserved, #reserved)``
    reserved points (FPS among them if there are more) come last, after ``P - k`` points sampled by FPS
    from the others; if the others are fewer than ``P - k``, more reserved points fill the gap. Plain FPS
    of the whole cloud gives a 2 cm sphere 0-2 of 512 points, because FPS spreads the points evenly over
    the ~1 m^2 of visible surface.
    """
    n = xyz.shape[0]
    res_idx = np.flatnonzero(reserved)
    if n <= num_points or num_reserved == 0 or res_idx.size == 0:
        return sample_indices(xyz, num_points, bucket_height)
    rest_idx = np.flatnonzero(~reserved)
    k = max(min(num_reserved, res_idx.size), num_points - rest_idx.size)
    chosen_res = res_idx[sample_indices(xyz[res_idx], k, bucket_height)] if k < res_idx.size else res_idx
    chosen_rest = rest_idx[sample_indices(xyz[rest_idx], num_points - k, bucket_height)]
    return np.concatenate([chosen_rest, chosen_res])


def sphere_pixel_mask(
    rays_world: np.ndarray,
    depth: np.ndarray,
    cam_pos: np.ndarray,
    center: np.ndarray,
    radius: float,
    tol: float,
) -> np.ndarray:
    """Boolean (H*W,) mask of the pixels that show a sphere (a visible, unoccluded part of it).

    ``rays_world`` (H*W, 3) are the pixel rays in the world frame at unit depth (``R_cam @ ray_cam``),
    ``depth`` (H, W) the rendered metric depth. A pixel shows the sphere when its ray meets the sphere and
    the rendered depth there equals the nearer intersection within ``tol`` (m): nearer means something
    occludes it, farther that the ray misses the drawn (tessellated) sphere at its silhouette.
    """
    oc = np.asarray(center, np.float64) - np.asarray(cam_pos, np.float64)
    a = np.einsum("ij,ij->i", rays_world, rays_world)
    b = rays_world @ oc
    c = float(oc @ oc) - radius * radius
    disc = b * b - a * c
    hit = disc >= 0.0
    z_hit = np.full(a.shape, np.inf)
    z_hit[hit] = (b[hit] - np.sqrt(disc[hit])) / a[hit]
    return hit & (z_hit > 0.0) & (np.abs(depth.reshape(-1).astype(np.float64) - z_hit) <= tol)


# --------------------------------------------------------------------------------------
# Target objects
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ResolvedTarget:
    """A :class:`~.tasks.TargetSpec` resolved to a MuJoCo frame: ``kind`` "body" or "site" and its index."""

    spec: TargetSpec
    kind: str
    index: int


def _resolve_target(model: Any, spec: TargetSpec, task: str) -> ResolvedTarget:
    obj_type = {
        "body": mujoco.mjtObj.mjOBJ_BODY,
        "joint": mujoco.mjtObj.mjOBJ_JOINT,
        "geom": mujoco.mjtObj.mjOBJ_GEOM,
        "site": mujoco.mjtObj.mjOBJ_SITE,
    }[spec.kind]
    idx = mujoco.mj_name2id(model, obj_type, spec.name)
    if idx < 0:
        raise RuntimeError(f"Target {spec} of task {task!r} does not exist in its MuJoCo model.")
    if spec.kind == "body":
        return ResolvedTarget(spec, "body", idx)
    if spec.kind == "joint":
        return ResolvedTarget(spec, "body", int(model.jnt_bodyid[idx]))
    if spec.kind == "geom":
        return ResolvedTarget(spec, "body", int(model.geom_bodyid[idx]))
    return ResolvedTarget(spec, "site", idx)


def resolve_targets(model: Any, task: str) -> list[ResolvedTarget]:
    """The frames of ``task``'s target objects in ``model`` (raises if the table names a missing one)."""
    name = check_task(task)
    return [_resolve_target(model, spec, name) for spec in TASK_TARGETS[name]]


_PARKED = 5.0
"""MetaWorld parks a task's unused goal marker at (10, 10, 10): any coordinate this large means parked."""


def goal_site_targets(env: Any) -> list[tuple[str, np.ndarray]]:
    """``(site name, position (3,))`` of a MetaWorld env's goal markers, placed at the task's goal.

    The sites are those of the env's ``_target_site_config``, the list MetaWorld moves at every step
    (``goal`` for most tasks; ``goal_lock``/``goal_unlock``, ``goal_open``/``goal_close``, ``mug_goal``,
    ``coffee_goal``, ``pegTop`` for a few; tasks without one, e.g. the button presses, give []). A marker
    MetaWorld parks at (10, 10, 10) stays there; every other one is placed at the env's goal
    ``_target_pos``, which is where MetaWorld puts it in 49 of the 50 tasks (pick-out-of-hole's list
    puts its goal marker on the object's start instead). Read at every call: goals change per episode.
    """
    try:
        config = env._target_site_config
        goal = env._target_pos
    except (AttributeError, AssertionError):  # not a MetaWorld env, or not reset yet (_target_pos None)
        return []
    out = []
    for name, pos in config:
        pos = np.asarray(pos, dtype=np.float64)[:3]
        parked = bool(np.abs(pos).max() >= _PARKED)
        out.append((str(name), pos if parked or goal is None else np.asarray(goal, np.float64)[:3]))
    return out


def read_object_pose(data: Any, targets: list[ResolvedTarget]) -> np.ndarray:
    """World poses of ``targets`` as (9n,) float32: per object ``[t(3), R[:,0](3), R[:,1](3)]``.

    Reads ``data.xpos/xmat`` (bodies) or ``data.site_xpos/site_xmat`` (sites) as they are; call
    ``mujoco.mj_forward`` first if positions may be stale.
    """
    out = []
    for t in targets:
        if t.kind == "body":
            pos, mat = data.xpos[t.index], data.xmat[t.index]
        else:
            pos, mat = data.site_xpos[t.index], data.site_xmat[t.index]
        out.append(pose9d_from_matrix_np(np.asarray(mat).reshape(3, 3), pos))
    return np.concatenate(out).astype(np.float32)


# --------------------------------------------------------------------------------------
# The builder
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scene:
    """What the observation builder needs from one MuJoCo env: its model and data and the env's own parts.

    Everything else (cameras, crop, sampling, state) comes from :class:`~.observation_config.ObservationConfig`.

    Attributes:
        model, data: the env's ``mujoco.MjModel`` / ``mujoco.MjData`` (read at every build, never copied).
        name: the task, for error messages.
        targets: the frames whose poses form ``object_pose`` (:class:`~.tasks.TargetSpec`), in order.
        prepare: called after ``mj_forward`` and before rendering, to draw what the env itself draws
            only in its own ``render()`` (MetaWorld's goal markers, Fetch's ``target0``); None: nothing.
        goal_sites: returns the names of the goal-marker sites (spheres) whose visible pixels may get
            ``ObservationConfig.goal_points`` of the points; read at every build (goals change).
        flipped_cameras: cameras whose renders come out rotated by 180 degrees (turned upright).
    """

    model: Any
    data: Any
    name: str
    targets: tuple[TargetSpec, ...]
    prepare: Callable[[], None] | None = None
    goal_sites: Callable[[], list[str]] = field(default=lambda: [])
    flipped_cameras: frozenset[str] = frozenset()


def _named_id(model: Any, kind: str, name: str, scene: str) -> int:
    """Id of the ``kind`` ("site", "body", "joint") called ``name``; RuntimeError if the model lacks it."""
    obj = {
        "site": mujoco.mjtObj.mjOBJ_SITE,
        "body": mujoco.mjtObj.mjOBJ_BODY,
        "joint": mujoco.mjtObj.mjOBJ_JOINT,
    }
    idx = int(mujoco.mj_name2id(model, obj[kind], name))
    if idx < 0:
        raise RuntimeError(
            f"{kind.capitalize()} {name!r}, which the observation state reads, is not in the model of {scene}"
        )
    return idx


def _site(model: Any, name: str, scene: str) -> int:
    return _named_id(model, "site", name, scene)


def _body(model: Any, name: str, scene: str) -> int:
    return _named_id(model, "body", name, scene)


def _qpos_addresses(model: Any, joints: tuple[str, ...] | list[str], scene: str) -> np.ndarray:
    ids = [_named_id(model, "joint", name, scene) for name in joints]
    return np.asarray([int(model.jnt_qposadr[j]) for j in ids], dtype=np.int64)


def state_reader(model: Any, state: str, scene: str = "this env") -> Callable[[Any], np.ndarray]:
    """A function ``data -> agent_pos (D,) float32`` for ``ObservationConfig.state`` on ``model``.

    Looks up the bodies, sites and joints once; raises RuntimeError if ``model`` lacks one (a state of
    another env family).
    """
    if state in ("tcp_fingers", "hand_fingers"):
        right, left = _site(model, "rightEndEffector", scene), _site(model, "leftEndEffector", scene)
        hand = _body(model, "hand", scene)

        def fingers(d: Any) -> np.ndarray:
            r, lft = d.site_xpos[right], d.site_xpos[left]
            # tcp_fingers: MetaWorld's tcp_center (finger midpoint); hand_fingers: the hand body, as DP3.
            first = (r + lft) / 2.0 if state == "tcp_fingers" else d.xpos[hand]
            return np.concatenate([first, r, lft]).astype(np.float32)

        return fingers
    if state == "hand_gripper":
        hand = _body(model, "hand", scene)
        rclaw, lclaw = _body(model, "rightclaw", scene), _body(model, "leftclaw", scene)

        def hand_gripper(d: Any) -> np.ndarray:
            gap = np.linalg.norm(d.xpos[rclaw] - d.xpos[lclaw])
            opening = np.clip(gap / 0.1, 0.0, 1.0)
            return np.concatenate([d.xpos[hand], [opening]]).astype(np.float32)

        return hand_gripper
    if state == "adroit_hand":
        adr = _qpos_addresses(model, ADROIT_HAND_JOINTS, scene)
        return lambda d: d.qpos[adr].astype(np.float32)
    if state == "fetch_gripper":
        grip = _site(model, "robot0:grip", scene)
        fingers_adr = _qpos_addresses(
            model, ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint"), scene
        )
        return lambda d: np.concatenate([d.site_xpos[grip], d.qpos[fingers_adr]]).astype(np.float32)
    raise ValueError(f"Unknown observation state {state!r}")


class MujocoObservationBuilder:
    """Turns the current state of any MuJoCo env into the observation dict (see module docstring).

    One builder per env: it owns one ``mujoco.Renderer`` (created with shadows and multisampling off,
    ~3x faster on CPU) and renders RGB and depth of ``camera_name`` in a single pass; each other camera
    of ``config.cameras`` costs one more RGB pass with the same renderer. Creating it sets
    ``model.vis.quality`` and, if ``config.camera_pos`` is given, ``model.cam_pos`` of ``camera_name``.
    The env-specific parts (target frames, goal markers, flipped cameras) come in a :class:`Scene`;
    :class:`ObservationBuilder` is the MetaWorld one, :mod:`.x_robotics` builds those of Adroit and Fetch.

    Args:
        scene: the env's model, data and table entries.
        config: observation settings (their ``state`` must read this env's robot).
    """

    def __init__(self, scene: Scene, config: ObservationConfig | None = None) -> None:
        self.scene = scene
        self.config = config or ObservationConfig()
        self.config.validate()
        self.model = scene.model
        self.data = scene.data
        cfg = self.config
        h, w = cfg.image_height, cfg.image_width

        self.cam_id = self._camera_id(cfg.camera_name, "camera_name")
        # RGB cameras of the observation (config.cameras; empty: `pixels` is camera_name's image alone).
        self.image_cameras: dict[str, int] = {name: self._camera_id(name, "cameras") for name in cfg.cameras}
        if cfg.camera_pos:  # [] keeps the model's placement
            self.model.cam_pos[self.cam_id] = np.asarray(cfg.camera_pos, dtype=np.float64)
        # Clipping planes (units of the extent) must be set before the renderer builds its context.
        self.model.vis.map.znear = cfg.znear
        self.model.vis.map.zfar = cfg.zfar
        self.model.vis.quality.shadowsize = 0
        self.model.vis.quality.offsamples = 0
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), w)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), h)
        self._renderer: mujoco.Renderer | None = mujoco.Renderer(self.model, h, w)
        # Planar reflections draw the scene a second time (~4 ms of ~12 at 128x128 on CPU) and change
        # nothing visible from the MetaWorld cameras; skybox stays (background of the RGB images).
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        _track(self)
        fovy = float(self.model.cam_fovy[self.cam_id])
        self._rays = pixel_rays(h, w, fovy)
        # Rays of the crop test; the same array unless the principal point is moved (dp3).
        self._crop_rays = (
            pixel_rays(h, w, fovy, cfg.crop_pixel_offset) if cfg.crop_pixel_offset else self._rays
        )
        self._lo = np.asarray(cfg.crop_min, dtype=np.float64)
        self._hi = np.asarray(cfg.crop_max, dtype=np.float64)
        rot = np.asarray(cfg.crop_rotation, dtype=np.float64).reshape(3, 3)
        # None = axis-aligned world box: the original code path, so the default preset is bit-identical.
        self._crop_rot: np.ndarray | None = None if np.array_equal(rot, np.eye(3)) else rot
        self._flip = cfg.camera_name in scene.flipped_cameras
        self.targets = [_resolve_target(self.model, spec, scene.name) for spec in scene.targets]
        self._agent_pos = state_reader(self.model, cfg.state, scene.name)
        self._site_ids: dict[str, int] = {}
        extent = float(self.model.stat.extent)
        self._znear = float(self.model.vis.map.znear) * extent
        self._zfar = float(self.model.vis.map.zfar) * extent
        self.timings_ms: dict[str, float] = {}
        """Wall time of the last :meth:`build`: ``render``, ``points``, ``fps``, ``total`` (+ ``cameras``) (ms)."""

    def _camera_id(self, name: str, option: str) -> int:
        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if cam_id < 0:
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise ValueError(
                f"Camera {name!r} (observation setting {option}) not in the MuJoCo model of {self.scene.name}; "
                f"cameras: {names}"
            )
        return int(cam_id)

    # -- sizes -------------------------------------------------------------------------

    @property
    def num_objects(self) -> int:
        """n, the number of target objects; ``object_pose`` has 9n entries."""
        return len(self.targets)

    @property
    def pose_dim(self) -> int:
        """Length of ``object_pose`` (9n)."""
        return POSE_DIM * self.num_objects

    # -- rendering ---------------------------------------------------------------------

    def _require_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            raise RuntimeError("ObservationBuilder was closed")
        return self._renderer

    def _linearize(self, buf: np.ndarray) -> np.ndarray:
        """MuJoCo's reversed-z depth buffer (``mjDEPTH_ZEROFAR``) -> metric depth along -z (m)."""
        n, f = self._znear, self._zfar
        return (f * n / (buf.astype(np.float64) * (f - n) + n)).astype(np.float32)

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray]:
        """Render the camera once, returning (rgb (H, W, 3) uint8, depth (H, W) float32 metres).

        Both are in MuJoCo's image convention (row 0 at the top of the rendered view), i.e. NOT
        flipped for corner2; ``depth`` is distance along the optical axis, as ``mujoco.Renderer``'s
        depth mode returns it. Reads colour and depth from the same frame buffer; falls back to two
        ``mujoco.Renderer`` passes if its internals differ from mujoco 3.3's.
        """
        r = self._require_renderer()
        r.update_scene(self.data, camera=self.cam_id)
        ctx = getattr(r, "_mjr_context", None)
        rect = getattr(r, "_rect", None)
        if ctx is None or rect is None:
            rgb = r.render().copy()
            r.enable_depth_rendering()
            try:
                depth = r.render().copy()
            finally:
                r.disable_depth_rendering()
            return rgb, depth
        gl = getattr(r, "_gl_context", None)
        if gl is not None:
            gl.make_current()
        h, w = self.config.image_height, self.config.image_width
        rgb = np.empty((h, w, 3), dtype=np.uint8)
        buf = np.empty((h, w), dtype=np.float32)
        mujoco.mjr_render(rect, r.scene, ctx)
        mujoco.mjr_readPixels(rgb, buf, rect, ctx)
        return np.ascontiguousarray(rgb[::-1]), self._linearize(buf[::-1])

    def render_rgb(self) -> np.ndarray:
        """RGB only (H, W, 3) uint8 via ``mujoco.Renderer`` (MuJoCo convention; for benchmarks/tests)."""
        r = self._require_renderer()
        r.update_scene(self.data, camera=self.cam_id)
        return r.render().copy()

    def render_depth(self) -> np.ndarray:
        """Depth only (H, W) float32 metres via ``mujoco.Renderer``'s depth mode (for benchmarks/tests)."""
        r = self._require_renderer()
        r.update_scene(self.data, camera=self.cam_id)
        r.enable_depth_rendering()
        try:
            return r.render().copy()
        finally:
            r.disable_depth_rendering()

    def render_segmentation(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's segmentation rendering of the camera: (objid, objtype), each (H*W,) int, row-major.

        Same camera and image convention as :meth:`render_rgbd` (not flipped): an independent ground
        truth of what each pixel shows (for benchmarks/tests).
        """
        r = self._require_renderer()
        r.update_scene(self.data, camera=self.cam_id)
        r.enable_segmentation_rendering()
        try:
            seg = r.render().copy()
        finally:
            r.disable_segmentation_rendering()
        return seg[..., 0].reshape(-1), seg[..., 1].reshape(-1)

    def to_upright(self, image: np.ndarray, camera: str | None = None) -> np.ndarray:
        """Undo the image flip of ``camera`` (default ``camera_name``; corner cameras: both axes).

        Other cameras pass through.
        """
        flip = self._flip if camera is None else camera in self.scene.flipped_cameras
        return np.ascontiguousarray(np.flip(image, (0, 1))) if flip else image

    def render_cameras(self, rgb: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Upright RGB images ``{camera: (H, W, 3) uint8}`` of ``config.cameras``, in that order.

        ``rgb`` is the image of ``camera_name`` from :meth:`render_rgbd` of the same state, reused
        when ``camera_name`` is listed; every other camera takes one RGB pass of the shared renderer.
        Call after ``mj_forward`` (:meth:`build` does).
        """
        r = self._require_renderer()
        out: dict[str, np.ndarray] = {}
        for name, cam_id in self.image_cameras.items():
            if cam_id == self.cam_id and rgb is not None:
                image = rgb
            else:
                r.update_scene(self.data, camera=cam_id)
                image = r.render()  # a new array
            out[name] = self.to_upright(image, name)
        return out

    # -- state and poses ---------------------------------------------------------------

    def agent_pos(self) -> np.ndarray:
        """Robot state (D,) float32, see ``ObservationConfig.state``."""
        return self._agent_pos(self.data)

    def object_pose(self) -> np.ndarray:
        """Target objects' world poses (9n,) float32: per object ``[t(3), R[:,0](3), R[:,1](3)]``."""
        return read_object_pose(self.data, self.targets)

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the camera: (position (3,), rotation matrix (3, 3)), camera looks along -z."""
        return self.data.cam_xpos[self.cam_id].copy(), self.data.cam_xmat[self.cam_id].reshape(3, 3).copy()

    # -- the observation ---------------------------------------------------------------

    def _site_id(self, name: str) -> int:
        sid = self._site_ids.get(name)
        if sid is None:
            sid = self._site_ids[name] = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name))
        return sid

    def goal_site_ids(self) -> list[int]:
        """Site ids of the scene's goal markers (``Scene.goal_sites``; MetaWorld: :func:`goal_site_targets`)."""
        ids = [self._site_id(name) for name in self.scene.goal_sites()]
        return [i for i in ids if i >= 0]

    def goal_pixel_mask(self, depth: np.ndarray) -> np.ndarray:
        """Boolean (H*W,) mask of the pixels that show one of the task's goal markers.

        Goal markers are spheres (every MetaWorld v3 goal site, Fetch's target0; others are skipped), so visibility is a
        ray-sphere test against the rendered depth: no extra render pass. Agrees with MuJoCo's
        segmentation rendering up to silhouette pixels (``tests/test_observation.py``).
        """
        h, w = self.config.image_height, self.config.image_width
        mask = np.zeros((h, w), dtype=bool)
        sites = self.goal_site_ids()
        if not sites:
            return mask.reshape(-1)
        cam_pos = np.asarray(self.data.cam_xpos[self.cam_id], np.float64)
        cam_rot = np.asarray(self.data.cam_xmat[self.cam_id], np.float64).reshape(3, 3)
        rays = self._rays.reshape(h, w, 3)
        f = camera_focal_px(float(self.model.cam_fovy[self.cam_id]), h)
        for sid in sites:
            if int(self.model.site_type[sid]) != int(mujoco.mjtGeom.mjGEOM_SPHERE):
                continue
            radius = float(self.model.site_size[sid][0])
            center = np.asarray(self.data.site_xpos[sid], np.float64)
            # Only the pixels around the sphere's projection can show it (~0.02 ms instead of ~0.3 ms).
            c_cam = cam_rot.T @ (center - cam_pos)
            z = -c_cam[2]
            if z <= radius:
                continue  # behind the camera, or the camera inside it
            u = (w - 1) / 2.0 + f * c_cam[0] / z
            v = (h - 1) / 2.0 - f * c_cam[1] / z
            half = f * radius / (z - radius) + 2.0
            u0, u1 = max(int(np.floor(u - half)), 0), min(int(np.ceil(u + half)) + 1, w)
            v0, v1 = max(int(np.floor(v - half)), 0), min(int(np.ceil(v + half)) + 1, h)
            if u0 >= u1 or v0 >= v1:
                continue  # out of view
            win_rays = rays[v0:v1, u0:u1].reshape(-1, 3) @ cam_rot.T
            # The drawn sphere is tessellated and the depth buffer quantised: 2 mm misses 2% of the
            # segmentation's marker pixels (silhouettes), max(2 mm, r/4) none, at 1-8% extra pixels
            # that lie within that distance of the marker (measured on reach/push/door-lock/faucet).
            tol = max(2e-3, 0.25 * radius)
            hit = sphere_pixel_mask(win_rays, depth[v0:v1, u0:u1], cam_pos, center, radius, tol)
            mask[v0:v1, u0:u1] |= hit.reshape(v1 - v0, u1 - u0)
        return mask.reshape(-1)

    def crop_keep(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points of every pixel (H*W, 3) float64 and the crop mask (H*W,) bool.

        The mask tests ``q = R p`` against the box, with p the pixel's point in the crop frame (world or
        camera, ``crop_frame``), unprojected with ``crop_pixel_offset`` (the returned points never are).
        ``build()`` uses :meth:`_crop`, which gives the same kept points without unprojecting the rest.
        """
        keep, _ = self._crop(depth)
        if self.config.crop_frame == "camera":
            return self._camera_to_world(self._rays * depth.reshape(-1, 1).astype(np.float64)), keep
        cam_pos, cam_mat = self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id]
        return depth_to_world_points(depth, self._rays, cam_pos, cam_mat), keep

    def _camera_to_world(self, p_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> world (N, 3) float64, row by row.

        Written element-wise (no matmul), so a point gets bit-identical coordinates whether it is
        transformed alone, among the kept ones, or with the whole image.
        """
        rot = np.asarray(self.data.cam_xmat[self.cam_id], np.float64).reshape(3, 3)
        pos = np.asarray(self.data.cam_xpos[self.cam_id], np.float64)
        return p_cam[:, 0:1] * rot[:, 0] + p_cam[:, 1:2] * rot[:, 1] + p_cam[:, 2:3] * rot[:, 2] + pos

    def _crop(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(crop mask (H*W,) bool, world points of the kept pixels (N, 3) float64)."""
        cfg = self.config
        if cfg.crop_frame == "camera":
            flat = depth.reshape(-1, 1).astype(np.float64)
            keep = crop_mask(self._crop_rays * flat, self._lo, self._hi, self._crop_rot)
            return keep, self._camera_to_world(self._rays[keep] * flat[keep])
        cam_pos, cam_mat = self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id]
        pts = depth_to_world_points(depth, self._rays, cam_pos, cam_mat)
        p_crop = (
            pts
            if self._crop_rays is self._rays
            else depth_to_world_points(depth, self._crop_rays, cam_pos, cam_mat)
        )
        keep = crop_mask(p_crop, self._lo, self._hi, self._crop_rot)
        return keep, pts[keep]

    def _with_colors(self, pts: np.ndarray, rgb: np.ndarray, keep: np.ndarray) -> np.ndarray:
        if not self.config.use_rgb:
            return pts
        colors = rgb.reshape(-1, 3)[keep].astype(np.float32) / 255.0
        return np.concatenate([pts, colors], axis=1)

    def crop_and_mark(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Cropped points (N, 3|6) float32 and, with ``goal_points > 0``, which of them show a goal (N,) bool."""
        keep, kept = self._crop(depth)
        cropped = self._with_colors(kept.astype(np.float32), rgb, keep)
        on_goal = self.goal_pixel_mask(depth)[keep] if self.config.goal_points > 0 else None
        return cropped, on_goal

    def sample(self, cropped: np.ndarray, on_goal: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`crop_and_mark` output -> (cloud (P, 3|6) float32, goal flag per row (P,) bool)."""
        cfg = self.config
        if cropped.shape[0] == 0:
            return np.zeros((cfg.num_points, cfg.point_dim), np.float32), np.zeros(cfg.num_points, bool)
        if on_goal is None:
            idx = sample_indices(cropped, cfg.num_points, cfg.fps_bucket_height)
            return cropped[idx], np.zeros(cfg.num_points, bool)
        idx = sample_with_reserve(cropped, on_goal, cfg.num_points, cfg.goal_points, cfg.fps_bucket_height)
        return cropped[idx], on_goal[idx]

    def build(self) -> dict[str, Any]:
        """The observation of the current state.

        Returns:
            ``{"pixels": (H, W, 3) uint8, "point_cloud": (P, 3|6) float32, "agent_pos": (D,) float32,
            "object_pose": (9n,) float32}``; the arrays are fresh copies. With ``config.cameras``,
            ``pixels`` is ``{camera: (H, W, 3) uint8}`` (:meth:`render_cameras`); ``timings_ms["render"]``
            then also counts the extra cameras' passes (``timings_ms["cameras"]``).
        """
        t0 = time.perf_counter()
        # Positions (xpos, site/cam poses) must match qpos: MetaWorld's reset writes object qpos
        # without recomputing them (assembly-v3's nut body is 18 cm off right after reset).
        # mj_forward leaves the trajectory unchanged (the solver warm start is only saved by mj_step).
        mujoco.mj_forward(self.model, self.data)
        if self.scene.prepare is not None:
            self.scene.prepare()
        rgb, depth = self.render_rgbd()
        tc = time.perf_counter()
        pixels = self.render_cameras(rgb) if self.image_cameras else self.to_upright(rgb)
        t1 = time.perf_counter()
        cropped, on_goal = self.crop_and_mark(rgb, depth)
        t2 = time.perf_counter()
        cloud, _ = self.sample(cropped, on_goal)
        t3 = time.perf_counter()
        obs = {
            "pixels": pixels,
            "point_cloud": np.ascontiguousarray(cloud, dtype=np.float32),
            "agent_pos": self.agent_pos(),
            "object_pose": self.object_pose(),
        }
        t4 = time.perf_counter()
        self.timings_ms = {
            "render": (t1 - t0) * 1e3,
            "points": (t2 - t1) * 1e3,
            "fps": (t3 - t2) * 1e3,
            "total": (t4 - t0) * 1e3,
        }
        if self.image_cameras:
            self.timings_ms["cameras"] = (t1 - tc) * 1e3
        return obs

    def close(self) -> None:
        """Free the renderer (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self) -> None:
        # No contextlib here: at interpreter exit it may already be torn down when this runs.
        try:  # noqa: SIM105
            self.close()
        except Exception:
            pass


class ObservationBuilder(MujocoObservationBuilder):
    """The MetaWorld builder: :class:`MujocoObservationBuilder` with a MetaWorld task's table entries.

    Targets from :data:`~.tasks.TASK_TARGETS`, goal markers from the env's ``_target_site_config``
    (:func:`goal_site_targets`), the corner cameras turned upright.

    Args:
        env: a raw MetaWorld env from :func:`make_metaworld_env`.
        task: its v3 task name (selects the target objects).
        config: observation settings.
    """

    def __init__(self, env: Any, task: str, config: ObservationConfig | None = None) -> None:
        self.task = check_task(task)
        self.env = env
        scene = Scene(
            model=env.model,
            data=env.data,
            name=self.task,
            targets=TASK_TARGETS[self.task],
            prepare=self.place_goal_markers,
            goal_sites=lambda: [name for name, _ in goal_site_targets(env)],
            flipped_cameras=_FLIPPED_CAMERAS,
        )
        super().__init__(scene, config)

    def place_goal_markers(self) -> None:
        """With ``goal_markers_at_target``, draw the goal markers at the goal (:func:`goal_site_targets`).

        ``mj_forward`` recomputes every site from the model, which puts the goal marker of some tasks
        away from the goal (sweep's at the world origin, assembly's pegTop off the table) and shows the
        unused second marker of door-lock/unlock and faucet-close. MetaWorld itself writes its goal sites' positions into
        ``data.site_xpos`` after each step, so its renders (and DP3's) show them there; this does the
        same. Rendering only: the next ``mj_step`` recomputes ``site_xpos`` anyway.
        """
        if not self.config.goal_markers_at_target:
            return
        for name, pos in goal_site_targets(self.env):
            sid = self._site_id(name)
            if sid >= 0:
                self.data.site_xpos[sid] = pos
