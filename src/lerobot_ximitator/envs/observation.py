"""The one MetaWorld observation builder, shared by the recorder and the ``x_metaworld`` eval env.

A policy must see at test time exactly what it saw in training, so both the demo recorder
(:mod:`lerobot_ximitator.data.recorder`) and the eval env (:mod:`lerobot_ximitator.envs.x_metaworld`)
build the underlying MetaWorld env with :func:`make_metaworld_env`, seed it with
:func:`reset_metaworld_env`, and turn its state into an observation with
:meth:`ObservationBuilder.build`:

* ``pixels``      uint8 (H, W, 3): RGB from ``config.camera_name``, upright;
* ``point_cloud`` float32 (P, 3) or (P, 6): world-frame xyz (+ rgb in [0, 1]) from the depth image of the
  same camera and the same render pass, cropped to ``config.crop_min/crop_max`` and reduced to P points
  by farthest point sampling (padded by repetition if fewer survive the crop);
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
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import fpsample  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_ximitator.envs.observation_config import ObservationConfig  # noqa: E402
from lerobot_ximitator.envs.tasks import TASK_TARGETS, TargetSpec, check_task  # noqa: E402
from lerobot_ximitator.pose import POSE_DIM, pose9d_from_matrix_np  # noqa: E402

_NO_MAX_PATH = 10**9
"""MetaWorld raises once ``curr_path_length`` reaches ``max_path_length``; our envs keep their own cap."""

_FLIPPED_CAMERAS = frozenset({"corner2"})
"""Cameras whose MetaWorld renders are rotated by 180 degrees (flipped on both image axes)."""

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


def pixel_rays(height: int, width: int, fovy_deg: float) -> np.ndarray:
    """Camera-frame points at unit depth for every pixel, row-major: (H*W, 3) float64.

    MuJoCo cameras look along -z with y up; image row v grows downwards, so
    ``p_cam = [(u - cx) z / f, -(v - cy) z / f, -z]`` with ``cx = (W-1)/2, cy = (H-1)/2``.
    """
    f = camera_focal_px(fovy_deg, height)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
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


def crop_mask(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Boolean (N,) mask of the points (N, >=3) inside the box ``lo <= xyz <= hi``."""
    xyz = points[:, :3]
    return np.all((xyz >= lo) & (xyz <= hi), axis=1)


def sample_points(points: np.ndarray, num_points: int, bucket_height: int = 5) -> np.ndarray:
    """Reduce (N, C) points to exactly (num_points, C), deterministically.

    N > P: farthest point sampling on xyz (``fpsample.bucket_fps_kdline_sampling``, start index 0).
    N <= P: all points, then repeated cyclically to fill P rows. N == 0: P rows of zeros.
    """
    n = points.shape[0]
    if n == 0:
        return np.zeros((num_points, points.shape[1]), dtype=points.dtype)
    if n <= num_points:
        return points[np.resize(np.arange(n), num_points)]
    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32)
    idx = fpsample.bucket_fps_kdline_sampling(xyz, num_points, h=bucket_height, start_idx=0)
    return points[np.asarray(idx, dtype=np.int64)]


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


class ObservationBuilder:
    """Turns the current state of a MetaWorld env into the observation dict (see module docstring).

    One builder per env: it owns one ``mujoco.Renderer`` (created with shadows and multisampling off,
    ~3x faster on CPU) and renders RGB and depth in a single pass. Creating it sets
    ``model.vis.quality`` and, if ``config.camera_pos`` is given, ``model.cam_pos`` of the camera.

    Args:
        env: a raw MetaWorld env from :func:`make_metaworld_env`.
        task: its v3 task name (selects the target objects).
        config: observation settings.
    """

    def __init__(self, env: Any, task: str, config: ObservationConfig | None = None) -> None:
        self.task = check_task(task)
        self.config = config or ObservationConfig()
        self.config.validate()
        self.env = env
        self.model = env.model
        self.data = env.data
        cfg = self.config
        h, w = cfg.image_height, cfg.image_width

        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, cfg.camera_name)
        if cam_id < 0:
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise ValueError(f"Camera {cfg.camera_name!r} not in the MuJoCo model; cameras: {names}")
        self.cam_id = int(cam_id)
        if cfg.camera_pos is not None:
            self.model.cam_pos[self.cam_id] = np.asarray(cfg.camera_pos, dtype=np.float64)
        self.model.vis.quality.shadowsize = 0
        self.model.vis.quality.offsamples = 0
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), w)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), h)
        self._renderer: mujoco.Renderer | None = mujoco.Renderer(self.model, h, w)
        # Planar reflections draw the scene a second time (~4 ms of ~12 at 128x128 on CPU) and change
        # nothing visible from the MetaWorld cameras; skybox stays (background of the RGB images).
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        _track(self)
        self._rays = pixel_rays(h, w, float(self.model.cam_fovy[self.cam_id]))
        self._lo = np.asarray(cfg.crop_min, dtype=np.float64)
        self._hi = np.asarray(cfg.crop_max, dtype=np.float64)
        self._flip = cfg.camera_name in _FLIPPED_CAMERAS
        self.targets = resolve_targets(self.model, self.task)
        self._site_right = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "rightEndEffector")
        self._site_left = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "leftEndEffector")
        self._body_hand = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._body_rclaw = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "rightclaw")
        self._body_lclaw = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "leftclaw")
        extent = float(self.model.stat.extent)
        self._znear = float(self.model.vis.map.znear) * extent
        self._zfar = float(self.model.vis.map.zfar) * extent
        self.timings_ms: dict[str, float] = {}
        """Wall time of the last :meth:`build`: ``render``, ``points``, ``fps``, ``total`` (ms)."""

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

    def to_upright(self, image: np.ndarray) -> np.ndarray:
        """Undo the camera's image flip (corner2: both axes); other cameras pass through."""
        return np.ascontiguousarray(np.flip(image, (0, 1))) if self._flip else image

    # -- state and poses ---------------------------------------------------------------

    def agent_pos(self) -> np.ndarray:
        """Robot state (D,) float32, see ``ObservationConfig.state``."""
        d = self.data
        if self.config.state == "tcp_fingers":
            right = d.site_xpos[self._site_right]
            left = d.site_xpos[self._site_left]
            tcp = (right + left) / 2.0
            return np.concatenate([tcp, right, left]).astype(np.float32)
        gap = np.linalg.norm(d.xpos[self._body_rclaw] - d.xpos[self._body_lclaw])
        opening = np.clip(gap / 0.1, 0.0, 1.0)
        return np.concatenate([d.xpos[self._body_hand], [opening]]).astype(np.float32)

    def object_pose(self) -> np.ndarray:
        """Target objects' world poses (9n,) float32: per object ``[t(3), R[:,0](3), R[:,1](3)]``."""
        return read_object_pose(self.data, self.targets)

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the camera: (position (3,), rotation matrix (3, 3)), camera looks along -z."""
        return self.data.cam_xpos[self.cam_id].copy(), self.data.cam_xmat[self.cam_id].reshape(3, 3).copy()

    # -- the observation ---------------------------------------------------------------

    def points_from_rgbd(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Cropped, sampled point cloud (P, 3|6) float32 from a :meth:`render_rgbd` pair."""
        cfg = self.config
        pts = depth_to_world_points(
            depth, self._rays, self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id]
        )
        keep = crop_mask(pts, self._lo, self._hi)
        pts = pts[keep].astype(np.float32)
        if cfg.use_rgb:
            colors = rgb.reshape(-1, 3)[keep].astype(np.float32) / 255.0
            pts = np.concatenate([pts, colors], axis=1)
        return pts

    def build(self) -> dict[str, np.ndarray]:
        """The observation of the current state.

        Returns:
            ``{"pixels": (H, W, 3) uint8, "point_cloud": (P, 3|6) float32, "agent_pos": (D,) float32,
            "object_pose": (9n,) float32}``; the arrays are fresh copies.
        """
        t0 = time.perf_counter()
        # Positions (xpos, site/cam poses) must match qpos: MetaWorld's reset writes object qpos
        # without recomputing them (assembly-v3's nut body is 18 cm off right after reset).
        # mj_forward leaves the trajectory unchanged (the solver warm start is only saved by mj_step).
        mujoco.mj_forward(self.model, self.data)
        rgb, depth = self.render_rgbd()
        t1 = time.perf_counter()
        pts = self.points_from_rgbd(rgb, depth)
        t2 = time.perf_counter()
        cloud = sample_points(pts, self.config.num_points, self.config.fps_bucket_height)
        t3 = time.perf_counter()
        obs = {
            "pixels": self.to_upright(rgb),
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
        return obs

    def close(self) -> None:
        """Free the renderer (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
