"""The shared MetaWorld observation builder: shapes, frames, determinism, target tables."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lerobot_ximitator.envs.metaworld_sim import (
    ObservationBuilder,
    make_metaworld_env,
    reset_metaworld_env,
    resolve_targets,
)
from lerobot_ximitator.envs.tasks import (
    DIFFICULTY_TO_TASKS,
    SUPPORTED_TASKS,
    TASK_TARGETS,
    check_task,
    resolve_tasks,
)
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.presets import PRESETS, dp3_crop_rotation
from lerobot_ximitator.observation.readers import read_object_pose
from lerobot_ximitator.observation.sampling import sample_indices, sample_points, sample_with_reserve
from lerobot_ximitator.pose import POSE_DIM, pose9d_to_matrix_np

BRIEF_TASKS = [
    "reach-v3",
    "push-v3",
    "pick-place-v3",
    "assembly-v3",
    "stick-pull-v3",
    "door-open-v3",
    "drawer-open-v3",
    "button-press-v3",
]


def _goal_pixels(builder: ObservationBuilder) -> np.ndarray:
    """(H*W,) bool: pixels that show one of the task's goal-marker sites, by segmentation."""
    objid, objtype = builder.render_segmentation()
    is_site = objtype == int(mujoco.mjtObj.mjOBJ_SITE)
    return is_site & np.isin(objid, builder.goal_site_ids())


def _target_points(builder: ObservationBuilder, body_ids: set[int]) -> np.ndarray:
    """World points of the pixels that show a visible geom of one of ``body_ids`` (segmentation pass)."""
    from lerobot_ximitator.observation.camera import depth_to_world_points, pixel_rays

    m = builder.model
    _, depth = builder.render_rgbd()
    cfg = builder.config
    rays = pixel_rays(cfg.image_height, cfg.image_width, float(m.cam_fovy[builder.cam_id]))
    pts = depth_to_world_points(depth, rays, *builder.camera_pose())
    objid, objtype = builder.render_segmentation()
    is_geom = (objtype == int(mujoco.mjtObj.mjOBJ_GEOM)) & (objid >= 0)
    on_target = np.zeros_like(is_geom)
    on_target[is_geom] = np.isin(m.geom_bodyid[objid[is_geom]], list(body_ids))
    return pts[on_target]


def _inside_geom_spheres(
    points: np.ndarray, builder: ObservationBuilder, body_ids: set[int], tol: float
) -> np.ndarray:
    m, d = builder.model, builder.data
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in body_ids]
    dist = np.linalg.norm(points[:, None, :3] - d.geom_xpos[geoms][None], axis=-1)
    return np.any(dist <= m.geom_rbound[geoms][None] + tol, axis=1)


def test_shapes_dtypes_and_crop(mw_builder):
    b = mw_builder("pick-place-v3")
    obs = b.build()
    assert set(obs) == {"pixels", "point_cloud", "agent_pos", "object_pose"}
    assert obs["pixels"].shape == (128, 128, 3) and obs["pixels"].dtype == np.uint8
    assert obs["point_cloud"].shape == (512, 3) and obs["point_cloud"].dtype == np.float32
    assert obs["agent_pos"].shape == (9,) and obs["agent_pos"].dtype == np.float32
    assert obs["object_pose"].shape == (POSE_DIM,) and obs["object_pose"].dtype == np.float32
    lo, hi = np.array(b.config.crop_min), np.array(b.config.crop_max)
    assert np.all(obs["point_cloud"] >= lo - 1e-6) and np.all(obs["point_cloud"] <= hi + 1e-6)
    # FPS keeps distinct points: no padding needed with thousands of points in the box.
    assert len(np.unique(obs["point_cloud"], axis=0)) == 512
    assert set(b.timings_ms) == {"render", "points", "fps", "total"}


def test_rgb_points_and_small_sizes(mw_builder):
    b = mw_builder("push-v3", image_height=64, image_width=96, num_points=256, use_rgb=True)
    obs = b.build()
    assert obs["pixels"].shape == (64, 96, 3)
    cloud = obs["point_cloud"]
    assert cloud.shape == (256, 6)
    assert cloud[:, 3:].min() >= 0.0 and cloud[:, 3:].max() <= 1.0


def test_pixels_are_the_upright_render(mw_builder):
    b = mw_builder("reach-v3")
    obs = b.build()
    raw = b.render_rgb()
    # corner2 renders rotated by 180 degrees; the observation flips both axes back.
    np.testing.assert_array_equal(obs["pixels"], raw[::-1, ::-1])
    rgb, _ = b.render_rgbd()
    np.testing.assert_array_equal(rgb, raw)  # the single-pass RGB equals mujoco.Renderer's


@pytest.mark.parametrize("preset", ["default", "dp3"])
def test_depth_is_metric(mw_builder, preset):
    """Single-pass depth equals mujoco.Renderer's depth mode and the ray-cast distance to the scene.

    dp3 moves the clipping planes (znear 0.1, zfar 1.5 extents): the linearisation must follow them.
    """
    b = mw_builder("assembly-v3", preset=preset)
    assert b.model.vis.map.znear == pytest.approx(b.config.znear)
    assert b.model.vis.map.zfar == pytest.approx(b.config.zfar)
    b.build()
    _, depth = b.render_rgbd()
    ref = b.render_depth()
    # Scene, not background: the single pass also draws the skybox, at 0.54-0.8 x zfar*extent (61-80 m;
    # dp3: 1.8-2.7 m, beyond anything its crop keeps), while the depth-only pass leaves it at the far plane.
    far_m = b.config.zfar * b.model.stat.extent
    near = ref < min(5.0, 0.5 * far_m)
    assert near.mean() > (0.5 if preset == "default" else 0.4)  # dp3 clips the floor beyond 3.4 m
    np.testing.assert_allclose(depth[near], ref[near], atol=1e-4)

    m, d = b.model, b.data
    from lerobot_ximitator.observation.camera import pixel_rays

    rays = pixel_rays(*depth.shape, float(m.cam_fovy[b.cam_id]))
    cam_pos, cam_rot = b.camera_pose()
    geomid = np.zeros(1, dtype=np.int32)
    checked = 0
    for v in range(4, depth.shape[0], 17):
        for u in range(4, depth.shape[1], 17):
            if not near[v, u]:
                continue
            ray_world = cam_rot @ rays[v * depth.shape[1] + u]
            dist = mujoco.mj_ray(m, d, cam_pos, ray_world / np.linalg.norm(ray_world), None, 1, -1, geomid)
            if dist < 0:
                continue
            # depth is along the optical axis; the ray distance is depth * |ray(z=1)|.
            expected = depth[v, u] * np.linalg.norm(ray_world)
            if abs(dist - expected) < 0.01:
                checked += 1
    # Pixel-centre rays hit what the pixel shows, except on silhouette edges.
    assert checked >= 20


def test_table_top_is_z0_and_points_in_world_frame(mw_builder):
    b = mw_builder("pick-place-v3")
    obs = b.build()
    z = obs["point_cloud"][:, 2]
    table_geom = b.model.geom(1)  # tablelink's top slab: box of half-height 0.027 centred at z=-0.027
    top = b.data.geom_xpos[table_geom.id][2] + b.model.geom_size[table_geom.id][2]
    assert abs(top) < 1e-6
    assert np.mean(np.abs(z) < 0.003) > 0.4  # most sampled points lie on the table top
    assert z.min() > -0.011


@pytest.mark.parametrize(("task", "body"), [("pick-place-v3", "obj"), ("drawer-open-v3", "drawer_link")])
def test_object_points_fall_inside_the_object(mw_builder, task, body):
    b = mw_builder(task)
    obs = b.build()
    bid = {b.model.body(body).id}
    pts = _target_points(b, bid)
    assert len(pts) >= 10, "target object should be visible from corner2"
    assert np.all(_inside_geom_spheres(pts, b, bid, tol=0.003))
    # ... and some of the sampled cloud lies on the object.
    assert np.any(_inside_geom_spheres(obs["point_cloud"], b, bid, tol=0.0))


def test_deterministic_for_a_state():
    cfg = ObservationConfig()
    out = []
    for _ in range(2):
        env = make_metaworld_env("assembly-v3")
        reset_metaworld_env(env, 7)
        b = ObservationBuilder(env, "assembly-v3", cfg)
        out.append(b.build())
        b.close()
    for key in out[0]:
        np.testing.assert_array_equal(out[0][key], out[1][key])


def test_seed_controls_initial_state(mw_builder):
    poses = [mw_builder("pick-place-v3", seed=s).object_pose() for s in (0, 0, 1)]
    np.testing.assert_array_equal(poses[0], poses[1])
    assert np.abs(poses[0][:3] - poses[2][:3]).max() > 1e-3


@pytest.mark.parametrize("task", BRIEF_TASKS)
def test_object_pose_matches_mujoco_bodies(mw_builder, task):
    b = mw_builder(task, seed=2)
    obs = b.build()
    pose = obs["object_pose"]
    assert pose.shape == (POSE_DIM * len(TASK_TARGETS[task]),)
    mats = pose9d_to_matrix_np(pose)
    for k, target in enumerate(b.targets):
        if target.kind == "body":
            pos, rot = b.data.xpos[target.index], b.data.xmat[target.index].reshape(3, 3)
        else:
            pos, rot = b.data.site_xpos[target.index], b.data.site_xmat[target.index].reshape(3, 3)
        np.testing.assert_allclose(mats[k, :3, 3], pos, atol=1e-6)
        np.testing.assert_allclose(mats[k, :3, :3], rot, atol=1e-5)
    if task in ("push-v3", "pick-place-v3"):
        np.testing.assert_allclose(pose[:3], b.data.body("obj").xpos, atol=1e-6)
    if task == "door-open-v3":
        assert b.targets[0].index == b.model.body("door_link").id
    if task == "stick-pull-v3":
        assert len(b.targets) == 2 and b.targets[0].index == b.model.body("stick").id


def test_every_task_table_entry_resolves():
    """Loads all 50 v3 envs (no renderer): every target frame exists and the poses are finite."""
    for task in SUPPORTED_TASKS:
        env = make_metaworld_env(task)
        reset_metaworld_env(env, 0)
        mujoco.mj_forward(env.model, env.data)
        targets = resolve_targets(env.model, task)
        pose = read_object_pose(env.data, targets)
        assert pose.shape == (POSE_DIM * len(targets),) and np.all(np.isfinite(pose))
        env.close()


def test_state_definitions(mw_builder):
    b = mw_builder("pick-place-v3", state="hand_gripper")
    obs = b.build()
    raw = b.env._get_obs()  # MetaWorld's own 39-d observation: obs[:4] = hand xyz + gripper opening
    np.testing.assert_allclose(obs["agent_pos"], raw[:4], atol=1e-6)
    b9 = mw_builder("pick-place-v3")
    state = b9.build()["agent_pos"]
    np.testing.assert_allclose(state[:3], b9.env.tcp_center, atol=1e-6)
    np.testing.assert_allclose(state[:3], (state[3:6] + state[6:9]) / 2, atol=1e-6)
    # DP3's agent_pos: get_endeff_pos() (the hand body), then the right and left finger sites.
    bh = mw_builder("pick-place-v3", preset="dp3")
    assert bh.config.state == "hand_fingers" and bh.config.state_names[0] == "hand.x"
    dp3_state = bh.build()["agent_pos"]
    assert dp3_state.shape == (9,)
    expected = np.concatenate(
        [
            bh.env.get_endeff_pos(),
            bh.env._get_site_pos("rightEndEffector"),
            bh.env._get_site_pos("leftEndEffector"),
        ]
    )
    np.testing.assert_allclose(dp3_state, expected, atol=1e-6)
    # The hand body is not the finger midpoint (4.5 cm from it).
    assert np.linalg.norm(dp3_state[:3] - (dp3_state[3:6] + dp3_state[6:9]) / 2) > 0.02


def test_sample_points_pads_deterministically():
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    out = sample_points(pts, 25)
    assert out.shape == (25, 3)
    np.testing.assert_array_equal(out[:10], pts)
    np.testing.assert_array_equal(out[10:20], pts)
    assert sample_points(np.zeros((0, 3), np.float32), 8).shape == (8, 3)
    rng = np.random.default_rng(0)
    many = rng.random((3000, 3)).astype(np.float32)
    a, b = sample_points(many, 100), sample_points(many, 100)
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a, axis=0)) == 100


def test_crop_that_keeps_few_points_still_returns_p_rows(mw_builder):
    b = mw_builder("reach-v3", crop_min=[-0.02, 0.6, -0.01], crop_max=[0.02, 0.62, 0.01], num_points=512)
    cloud = b.build()["point_cloud"]
    assert cloud.shape == (512, 3)
    assert len(np.unique(cloud, axis=0)) < 512


def test_unsupported_task_errors():
    with pytest.raises(ValueError, match="not supported.*Supported tasks.*assembly-v3"):
        check_task("make-coffee-v3")
    with pytest.raises(ValueError, match="not supported"):
        make_metaworld_env("reach-v2")
    with pytest.raises(ValueError, match="not supported"):
        resolve_tasks("hard,flip-pancake-v3")
    groups = resolve_tasks("hard,reach-v3")
    assert groups["hard"] == DIFFICULTY_TO_TASKS["hard"] and groups["reach-v3"] == ["reach-v3"]


def test_bad_observation_config():
    with pytest.raises(ValueError):
        ObservationConfig(state="joint_angles")
    with pytest.raises(ValueError):
        ObservationConfig(crop_min=[0, 0, 0], crop_max=[1, -1, 1])
    with pytest.raises(ValueError, match="camera_name 'nope' is not a camera of the metaworld models"):
        ObservationConfig(camera_name="nope")
    with pytest.raises(ValueError, match="'fixed' is not a camera of the metaworld models"):
        ObservationConfig(camera_name="fixed")  # an Adroit camera with a MetaWorld state
    with pytest.raises(ValueError, match="Fetch cameras"):
        ObservationConfig(preset="fetch", cameras=["corner2"])


@pytest.mark.parametrize(("task", "preset"), [("stick-pull-v3", "default"), ("pick-out-of-hole-v3", "dp3")])
def test_build_does_not_change_the_trajectory(task, preset):
    """``build()`` calls mj_forward (and, with dp3, writes the goal sites' positions); the simulated
    trajectory must be bit-identical with or without it."""
    import metaworld.policies

    from lerobot_ximitator.envs.tasks import expert_policy_name

    finals = []
    for observe in (False, True):
        env = make_metaworld_env(task)
        raw = reset_metaworld_env(env, 1)
        builder = ObservationBuilder(env, task, ObservationConfig(preset=preset)) if observe else None
        policy = getattr(metaworld.policies, expert_policy_name(task))()
        for _ in range(60):
            if builder is not None:
                builder.build()
            raw, *_ = env.step(np.clip(policy.get_action(raw), -1, 1))
        finals.append(env.data.qpos.copy())
        if builder is not None:
            builder.close()
        env.close()
    np.testing.assert_array_equal(finals[0], finals[1])


# --------------------------------------------------------------------------------------
# Presets, the oriented crop, and the goal marker
# --------------------------------------------------------------------------------------

_DP3_FIELDS = {
    "camera_pos": [0.6, 0.295, 0.8],
    "znear": 0.1,
    "zfar": 1.5,
    "image_height": 128,
    "image_width": 128,
    "num_points": 512,
    "crop_frame": "camera",
    "crop_min": [-0.5, -1.5, -0.795],
    "crop_max": [1.0, -0.4, 100.0],
    "crop_pixel_offset": 0.5,
    "state": "hand_fingers",
    "use_rgb": False,
}


def test_presets_resolve_and_explicit_fields_override():
    legacy = ObservationConfig()
    # The default preset is what ObservationConfig() gave before presets existed: old sidecars stay valid.
    assert legacy.to_dict() == {
        "image_height": 128,
        "image_width": 128,
        "camera_name": "corner2",
        "camera_pos": [0.75, 0.075, 0.7],
        "znear": 0.01,
        "zfar": 50.0,
        "num_points": 512,
        "use_rgb": False,
        "crop_frame": "world",
        "crop_rotation": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "crop_min": [-0.55, 0.25, -0.01],
        "crop_max": [0.55, 1.05, 0.6],
        "crop_pixel_offset": 0.0,
        "fps_bucket_height": 5,
        "state": "tcp_fingers",
        "goal_points": 0,
        "goal_markers_at_target": False,
        "cameras": [],
        "depth": False,
    }
    dp3 = ObservationConfig(preset="dp3")
    for name, value in _DP3_FIELDS.items():
        assert getattr(dp3, name) == value, name
    assert dp3.goal_points == 16 and dp3.goal_markers_at_target
    exact = ObservationConfig(preset="dp3_exact")
    assert exact.goal_points == 0 and {k: v for k, v in exact.to_dict().items() if k != "goal_points"} == {
        k: v for k, v in dp3.to_dict().items() if k != "goal_points"
    }
    # DP3's rotation, written as in its code: p -> p @ (Rx(61.4) @ Ry(-7)).T.
    a, b = np.deg2rad(61.4), np.deg2rad(-7.0)
    rx = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    np.testing.assert_allclose(np.reshape(dp3.crop_rotation, (3, 3)), rx @ ry, atol=1e-12)
    np.testing.assert_allclose(dp3_crop_rotation(), (rx @ ry).ravel(), atol=1e-12)

    # An explicit field wins over the preset, also when it equals the default preset's value.
    mixed = ObservationConfig(
        preset="dp3", num_points=1024, state="tcp_fingers", camera_pos=[0.75, 0.075, 0.7]
    )
    assert (
        mixed.num_points == 1024 and mixed.state == "tcp_fingers" and mixed.camera_pos == [0.75, 0.075, 0.7]
    )
    assert mixed.znear == 0.1 and mixed.crop_frame == "camera"  # the rest stays dp3's
    # to_dict is the resolved settings; equal settings compare equal whatever the preset name.
    assert "preset" not in dp3.to_dict()
    assert ObservationConfig(preset="default", **dp3.to_dict()).to_dict() == dp3.to_dict()
    assert ObservationConfig.from_dict(dp3.to_dict()).to_dict() == dp3.to_dict()
    old_sidecar = {
        k: v for k, v in legacy.to_dict().items() if k not in ("znear", "zfar", "goal_points", "depth")
    }
    assert ObservationConfig.from_dict(old_sidecar).to_dict() == legacy.to_dict()
    # Presets are not shared mutable state.
    dp3.crop_min[0] = 5.0
    assert ObservationConfig(preset="dp3").crop_min[0] == -0.5 and PRESETS["dp3"]["crop_min"][0] == -0.5


def test_bad_preset_settings_are_clear_errors():
    with pytest.raises(ValueError, match=r"Unknown observation preset 'dp4'.*dp3"):
        ObservationConfig(preset="dp4")
    with pytest.raises(ValueError, match="not a rotation"):
        ObservationConfig(crop_rotation=[1, 0, 0, 0, 2, 0, 0, 0, 1])
    with pytest.raises(ValueError, match="reflection"):
        ObservationConfig(crop_rotation=[1, 0, 0, 0, 1, 0, 0, 0, -1])
    with pytest.raises(ValueError, match="crop_frame"):
        ObservationConfig(crop_frame="robot")
    with pytest.raises(ValueError, match="goal_points"):
        ObservationConfig(num_points=16, goal_points=16)
    with pytest.raises(ValueError, match="znear < zfar"):
        ObservationConfig(znear=2.0, zfar=1.5)
    with pytest.raises(ValueError, match="camera_pos"):
        ObservationConfig(camera_pos=[0.1, 0.2])
    with pytest.raises(ValueError, match="Unknown observation settings"):
        ObservationConfig.from_dict({"num_points": 512, "colour": True})
    assert ObservationConfig(camera_pos=[]).camera_pos == []  # keep the model's camera


def _dp3_reference_mask(builder: ObservationBuilder, depth: np.ndarray) -> np.ndarray:
    """DP3's own crop of a depth image, rewritten from its description (H*W,) bool.

    DP3 unprojects with OpenCV intrinsics (cx = W/2, cy = H/2, y down, z forward), multiplies by
    diag(1, -1, -1) (its "camera to world" rotation, since the camera it reads the pose of sits at the
    origin unrotated), rotates by Rx(61.4) @ Ry(-7) (``p @ T.T``) and keeps the points strictly inside
    x (-0.5, 1), y (-1.5, -0.4), z (-0.795, 100).
    """
    h, w = depth.shape
    f = 0.5 * h / np.tan(np.deg2rad(builder.model.cam_fovy[builder.cam_id]) / 2)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth.astype(np.float64)
    cv = np.stack([(u - w / 2) * z / f, (v - h / 2) * z / f, z], axis=-1).reshape(-1, 3)
    p = cv * np.array([1.0, -1.0, -1.0])
    a, b = np.deg2rad(61.4), np.deg2rad(-7.0)
    rx = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    q = p @ (rx @ ry).T
    return np.all((q > [-0.5, -1.5, -0.795]) & (q < [1.0, -0.4, 100.0]), axis=1)


@pytest.mark.parametrize("task", ["reach-v3", "assembly-v3"])
def test_dp3_crop_keeps_what_dp3_keeps(mw_builder, task):
    b = mw_builder(task, seed=1, preset="dp3")
    b.build()
    _, depth = b.render_rgbd()
    pts, keep = b.crop_keep(depth)
    ref = _dp3_reference_mask(b, depth)
    # Same pixels (up to rounding on the box faces: DP3 tests strictly inside, we include the faces).
    assert keep.sum() > 2000
    assert np.sum(keep != ref) <= 3, f"{np.sum(keep != ref)} of {keep.size} pixels disagree"
    # Without DP3's half-pixel principal point the same box keeps most of the table top as well.
    unshifted = ObservationBuilder(b.env, task, ObservationConfig(preset="dp3", crop_pixel_offset=0.0))
    pts0, keep0 = unshifted.crop_keep(depth)
    unshifted.close()
    np.testing.assert_array_equal(pts0, pts)  # returned points never depend on the offset
    assert keep0.sum() > 2 * keep.sum()
    # The rotated camera-frame box is the workspace, in the world frame: objects, gripper, walls, and
    # little of the table top (z = 0).
    kept = pts[keep]
    assert kept[:, 2].min() > -0.01 and kept[:, 2].max() < 0.75
    assert np.mean(np.abs(kept[:, 2]) < 0.005) < 0.15
    assert np.mean(np.abs(pts0[keep0][:, 2]) < 0.005) > 0.5
    assert kept[:, 0].min() > -0.75 and kept[:, 0].max() < 0.5 and kept[:, 1].min() > 0.15
    cloud = b.build()["point_cloud"]
    assert cloud.shape == (512, 3) and len(np.unique(cloud, axis=0)) == 512


def _goal_points_in_cloud(builder: ObservationBuilder, cloud: np.ndarray) -> tuple[int, int]:
    """(cloud rows that are goal-marker pixels, goal-marker pixels in the crop), by segmentation."""
    _, depth = builder.render_rgbd()
    pts, keep = builder.crop_keep(depth)
    goal = _goal_pixels(builder) & keep
    goal_pts = pts[goal].astype(np.float32)
    rows = {tuple(r) for r in goal_pts}
    return sum(tuple(r) in rows for r in cloud[:, :3]), int(goal.sum())


def _assert_goal_visible(builder: ObservationBuilder, cloud: np.ndarray, wanted: int) -> None:
    in_cloud, visible = _goal_points_in_cloud(builder, cloud)
    assert visible > 0, "the goal marker should be in view"
    assert in_cloud >= min(wanted, visible), (
        f"goal marker: {in_cloud} of {cloud.shape[0]} points, {visible} visible"
    )


@pytest.mark.parametrize("task", ["reach-v3", "push-v3"])
def test_goal_marker_is_visible_in_the_cloud(task):
    """With dp3 every visible goal-marker pixel (up to 16) is in the cloud, along the expert's episode.

    The same check fails for plain FPS (dp3_exact), which gives the marker 1-5 of its 7-19 visible
    pixels: the test has teeth.
    """
    import metaworld.policies

    from lerobot_ximitator.envs.tasks import expert_policy_name
    from lerobot_ximitator.envs.x_metaworld import XMetaWorldEnv

    missing_with_plain_fps = 0
    for seed in (0, 3):
        envs = {
            p: XMetaWorldEnv(task, obs=ObservationConfig(preset=p), terminate_on_success=False)
            for p in ("dp3", "dp3_exact")
        }
        policy = getattr(metaworld.policies, expert_policy_name(task))()
        obs = {p: e.reset(seed=seed)[0] for p, e in envs.items()}
        for t in range(40):
            if t % 8 == 0:
                _assert_goal_visible(envs["dp3"].builder, obs["dp3"]["point_cloud"], 16)
                try:
                    _assert_goal_visible(envs["dp3_exact"].builder, obs["dp3_exact"]["point_cloud"], 16)
                except AssertionError:
                    missing_with_plain_fps += 1
            action = np.clip(policy.get_action(envs["dp3"].raw_obs), -1, 1)
            obs = {p: e.step(action)[0] for p, e in envs.items()}
        for e in envs.values():
            e.close()
    assert missing_with_plain_fps >= 8  # of the 10 checked states


def test_goal_pixel_mask_agrees_with_segmentation(mw_builder):
    """The builder's ray-sphere goal mask finds every goal pixel MuJoCo's segmentation finds, and little else."""
    found = extra = truth = 0
    for task in ("reach-v3", "push-v3", "door-lock-v3"):
        for preset in ("default", "dp3"):
            b = mw_builder(task, seed=2, preset=preset)
            b.build()
            _, depth = b.render_rgbd()
            mask, seg = b.goal_pixel_mask(depth), _goal_pixels(b)
            truth, found, extra = truth + seg.sum(), found + (mask & seg).sum(), extra + (mask & ~seg).sum()
    assert truth > 30
    assert found == truth
    assert extra <= 0.1 * truth


def test_goal_markers_at_target(mw_builder):
    """sweep's goal site sits at the world origin under mj_forward; dp3 draws it at the goal.

    door-lock's unused marker (goal_unlock) stays where MetaWorld parks it, out of sight.
    """
    stale = mw_builder("sweep-v3", seed=0)
    stale.build()
    sid = stale.model.site("goal").id
    assert np.linalg.norm(stale.data.site_xpos[sid] - stale.env._target_pos) > 0.3
    moved = mw_builder("sweep-v3", seed=0, preset="dp3")
    moved.build()
    np.testing.assert_allclose(moved.data.site_xpos[sid], moved.env._target_pos, atol=1e-9)
    lock = mw_builder("door-lock-v3", seed=0, preset="dp3")
    lock.build()
    np.testing.assert_allclose(lock.data.site("goal_lock").xpos, lock.env._target_pos, atol=1e-9)
    np.testing.assert_allclose(lock.data.site("goal_unlock").xpos, [10.0, 10.0, 10.0])


def test_sample_with_reserve():
    rng = np.random.default_rng(0)
    big = rng.random((4000, 3)).astype(np.float32)
    small = (0.5 + 0.01 * rng.random((40, 3))).astype(np.float32)  # a 1 cm blob inside the big cube
    pts = np.concatenate([big, small])
    reserved = np.zeros(len(pts), bool)
    reserved[4000:] = True
    plain = sample_indices(pts, 256)
    assert reserved[plain].sum() <= 2  # FPS alone all but ignores a small blob
    idx = sample_with_reserve(pts, reserved, 256, 16)
    assert idx.shape == (256,) and len(np.unique(idx)) == 256
    assert reserved[idx].sum() == 16 and reserved[idx[-16:]].all()  # reserved rows come last
    np.testing.assert_array_equal(idx, sample_with_reserve(pts, reserved, 256, 16))  # deterministic
    # Fewer reserved points than the budget: all of them.
    few = reserved.copy()
    few[4010:] = False
    idx = sample_with_reserve(pts, few, 256, 16)
    assert few[idx].sum() == 10 and len(np.unique(idx)) == 256
    # Too few others to fill P - k: more reserved points fill the gap, still P distinct rows.
    idx = sample_with_reserve(pts[3950:], reserved[3950:], 80, 16)
    assert len(np.unique(idx)) == 80 and reserved[3950:][idx].sum() == 30
    # N <= P: every point, as without a reserve.
    np.testing.assert_array_equal(
        sample_with_reserve(pts[:100], reserved[:100], 128, 16), sample_indices(pts[:100], 128)
    )
    # Small sets work (fpsample needs 2**h <= N: h is lowered for them).
    assert len(np.unique(sample_indices(small[:20], 10))) == 10
