"""The shared MetaWorld observation builder: shapes, frames, determinism, target tables."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lerobot_ximitator.envs.observation import (
    ObservationBuilder,
    make_metaworld_env,
    read_object_pose,
    reset_metaworld_env,
    resolve_targets,
    sample_points,
)
from lerobot_ximitator.envs.observation_config import ObservationConfig
from lerobot_ximitator.envs.tasks import (
    DIFFICULTY_TO_TASKS,
    SUPPORTED_TASKS,
    TASK_TARGETS,
    check_task,
    resolve_tasks,
)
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


def _target_points(builder: ObservationBuilder, body_ids: set[int]) -> np.ndarray:
    """World points of the pixels that show a visible geom of one of ``body_ids`` (segmentation pass)."""
    from lerobot_ximitator.envs.observation import depth_to_world_points, pixel_rays

    m, d = builder.model, builder.data
    _, depth = builder.render_rgbd()
    r = builder._renderer
    r.update_scene(d, camera=builder.cam_id)
    r.enable_segmentation_rendering()
    try:
        seg = r.render().copy()
    finally:
        r.disable_segmentation_rendering()
    cfg = builder.config
    rays = pixel_rays(cfg.image_height, cfg.image_width, float(m.cam_fovy[builder.cam_id]))
    pts = depth_to_world_points(depth, rays, *builder.camera_pose())
    objid, objtype = seg[..., 0].reshape(-1), seg[..., 1].reshape(-1)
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


def test_depth_is_metric(mw_builder):
    """Single-pass depth equals mujoco.Renderer's depth mode and the ray-cast distance to the scene."""
    b = mw_builder("assembly-v3")
    b.build()
    _, depth = b.render_rgbd()
    ref = b.render_depth()
    near = ref < 5.0  # scene, not the skybox background
    assert near.mean() > 0.5
    np.testing.assert_allclose(depth[near], ref[near], atol=1e-4)

    m, d = b.model, b.data
    from lerobot_ximitator.envs.observation import pixel_rays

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
    with pytest.raises(ValueError, match="Camera"):
        env = make_metaworld_env("reach-v3")
        ObservationBuilder(env, "reach-v3", ObservationConfig(camera_name="nope"))


def test_build_does_not_change_the_trajectory():
    """``build()`` calls mj_forward; the simulated trajectory must be bit-identical with or without it."""
    import metaworld.policies

    from lerobot_ximitator.envs.tasks import expert_policy_name

    finals = []
    for observe in (False, True):
        env = make_metaworld_env("stick-pull-v3")
        raw = reset_metaworld_env(env, 1)
        builder = ObservationBuilder(env, "stick-pull-v3") if observe else None
        policy = getattr(metaworld.policies, expert_policy_name("stick-pull-v3"))()
        for _ in range(60):
            if builder is not None:
                builder.build()
            raw, *_ = env.step(np.clip(policy.get_action(raw), -1, 1))
        finals.append(env.data.qpos.copy())
        if builder is not None:
            builder.close()
        env.close()
    np.testing.assert_array_equal(finals[0], finals[1])
