"""The one observation builder: the current state of any MuJoCo env -> the observation dict.

Shared by the recorder and every eval env (``x_metaworld``, ``x_adroit``, ``x_fetch``), so a policy sees
at test time exactly what it saw in training. An env supplies a :class:`~.scene.Scene` (its model,
data, target frames, goal markers, flipped cameras); everything else comes from
:class:`~.config.ObservationConfig`. :meth:`MujocoObservationBuilder.build` returns ``pixels`` (upright
RGB of one or more cameras), ``point_cloud`` (world-frame points of ``camera_name``'s depth in the same
render pass, cropped and sampled to P: :mod:`.camera`, :mod:`.sampling`) or, in depth mode, that
camera's ``depth``, ``agent_pos`` (:mod:`.readers`) and ``object_pose`` (ground truth, which the eval
envs put in ``info`` only, never in the observation).

Everything is a deterministic function of the MuJoCo state (FPS starts at a fixed index). The
MetaWorld scene is :mod:`lerobot_ximitator.envs.metaworld_sim`, Adroit's and Fetch's
:mod:`lerobot_ximitator.envs.x_robotics`.
"""

from __future__ import annotations

import atexit
import contextlib
import time
import weakref
from typing import Any

import mujoco
import numpy as np

from lerobot_ximitator.observation.camera import (
    camera_focal_px,
    crop_mask,
    depth_to_world_points,
    pixel_rays,
    sphere_pixel_mask,
)
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.depth import CameraCalibration, depth_to_millimetres
from lerobot_ximitator.observation.readers import (
    read_camera_calibration,
    read_object_pose,
    resolve_target,
    state_reader,
)
from lerobot_ximitator.observation.sampling import sample_indices, sample_with_reserve
from lerobot_ximitator.observation.scene import Scene
from lerobot_ximitator.pose import POSE_DIM

_LIVE_BUILDERS: weakref.WeakSet[MujocoObservationBuilder] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_live_builders() -> None:
    # Free EGL contexts before interpreter teardown; freeing them from __del__ at exit raises EGLError.
    for builder in list(_LIVE_BUILDERS):
        with contextlib.suppress(Exception):
            builder.close()


def _track(builder: MujocoObservationBuilder) -> None:
    global _ATEXIT_REGISTERED
    _LIVE_BUILDERS.add(builder)
    if not _ATEXIT_REGISTERED:
        # Registered after mujoco.egl's own atexit(eglTerminate) (made with the first context), so
        # it runs before it: atexit is last-in, first-out.
        atexit.register(_close_live_builders)
        _ATEXIT_REGISTERED = True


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
        self.targets = [resolve_target(self.model, spec, scene.name) for spec in scene.targets]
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
        cam_pos, cam_mat = self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id]
        return depth_to_world_points(depth, self._rays, cam_pos, cam_mat), keep

    def _crop(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(crop mask (H*W,) bool, world points of the kept pixels (N, 3) float64)."""
        cfg = self.config
        cam_pos, cam_mat = self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id]
        if cfg.crop_frame == "camera":
            flat = depth.reshape(-1, 1).astype(np.float64)
            keep = crop_mask(self._crop_rays * flat, self._lo, self._hi, self._crop_rot)
            # column by column (camera.depth_to_points): the kept points' bits are the whole image's
            return keep, depth_to_world_points(flat[keep], self._rays[keep], cam_pos, cam_mat)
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
            then also counts the extra cameras' passes (``timings_ms["cameras"]``). With ``config.depth``,
            ``depth`` (H, W, 1) uint16 millimetres of ``camera_name``, upright, replaces ``point_cloud``
            (:meth:`camera_calibration` says how to unproject it).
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
        obs: dict[str, Any] = {"pixels": pixels}
        if self.config.depth:  # an RGB-D camera's output instead of the cloud
            obs["depth"] = depth_to_millimetres(self.to_upright(depth))[..., None]
            t2 = t3 = time.perf_counter()
        else:
            cropped, on_goal = self.crop_and_mark(rgb, depth)
            t2 = time.perf_counter()
            cloud, _ = self.sample(cropped, on_goal)
            t3 = time.perf_counter()
            obs["point_cloud"] = np.ascontiguousarray(cloud, dtype=np.float32)
        obs["agent_pos"] = self.agent_pos()
        obs["object_pose"] = self.object_pose()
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

    def camera_calibration(self) -> CameraCalibration:
        """The calibration of ``camera_name`` as the observation shows it (upright), in the world frame:
        what a real RGB-D camera's calibration file holds (:func:`~.readers.read_camera_calibration`)."""
        cfg = self.config
        color = cfg.camera_name if cfg.camera_name in self.image_cameras else None
        return read_camera_calibration(
            self.model, self.data, self.cam_id, cfg.image_height, cfg.image_width, self._flip, color
        )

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
