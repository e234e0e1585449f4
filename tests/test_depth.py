"""Depth images -> point clouds: one geometry for simulated and real cameras, the calibration file, the
preprocessor step in every layout LeRobot gives depth in, and the bad inputs a real camera produces."""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest
import torch

from lerobot_ximitator.depth_step import DepthToPointCloudStep, depth_key
from lerobot_ximitator.envs.metaworld_sim import ObservationBuilder, make_metaworld_env, reset_metaworld_env
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.observation.camera import Intrinsics, pixel_rays
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.depth import (
    CameraCalibration,
    CloudSettings,
    DepthCloudMaker,
    depth_to_millimetres,
    load_calibration,
    parse_calibration,
)

H, W = 48, 64


def calib(**kw) -> CameraCalibration:
    """A camera 1 m above the origin looking straight down (OpenCV frame: z forward = world -z)."""
    pose = [[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]]
    return CameraCalibration(**{"width": W, "height": H, "fx": 50.0, "fy": 50.0, "cx": (W - 1) / 2,
                                "cy": (H - 1) / 2, "camera_to_base": pose, **kw})  # fmt: skip


def settings(**kw) -> CloudSettings:
    return CloudSettings(**{"num_points": 64, "crop_min": [-1, -1, -0.01], "crop_max": [1, 1, 0.5], **kw})


def table_depth(mm: int = 1000) -> np.ndarray:
    """The table (z = 0) seen from 1 m: depth 1000 mm everywhere, a 10 cm box in the middle."""
    d = np.full((H, W), mm, dtype=np.uint16)
    d[20:28, 28:36] = mm - 100
    return d


# --- one geometry -----------------------------------------------------------------------------


def test_mujoco_rays_are_the_pinhole_rays_in_mujocos_frame():
    intr = Intrinsics.mujoco(45.0, H, W)
    assert intr.fx == intr.fy == pytest.approx(0.5 * H / np.tan(np.deg2rad(22.5)))
    assert (intr.cx, intr.cy) == ((W - 1) / 2, (H - 1) / 2)
    np.testing.assert_array_equal(pixel_rays(H, W, 45.0), intr.rays() * [1.0, -1.0, -1.0])


@pytest.mark.parametrize(
    "camera", ["corner2", "topview"]
)  # corner2's image is flipped upright, topview's not
def test_a_simulated_cameras_depth_gives_the_builders_points_bit_for_bit(camera):
    """The builder's cropped points and the depth path's (calibration read from MuJoCo, the same depth
    in metres) are the same set of points, bit for bit: simulated and real clouds come from one code."""
    env = make_metaworld_env("door-open-v3")
    reset_metaworld_env(env, 3)
    placement = {} if camera == "corner2" else {"camera_pos": []}  # topview where the model puts it
    builder = ObservationBuilder(env, "door-open-v3", ObservationConfig(camera_name=camera, **placement))
    try:
        mujoco.mj_forward(builder.model, builder.data)
        _, depth = builder.render_rgbd()
        _, kept = builder._crop(depth)
        cam = dataclasses.replace(builder.camera_calibration(), depth_unit_m=1.0)
        cfg = builder.config
        maker = DepthCloudMaker({camera: cam}, CloudSettings(num_points=512, depth_min=0.0, depth_max=1e9,
                                                              crop_min=cfg.crop_min, crop_max=cfg.crop_max))  # fmt: skip
        pts = maker.camera_points(camera, builder.to_upright(depth))
    finally:
        builder.close()
        env.close()
    assert len(kept) > 400
    np.testing.assert_array_equal(np.array(sorted(map(tuple, pts))), np.array(sorted(map(tuple, kept))))


def test_depth_mode_gives_the_cameras_depth_in_millimetres_registered_to_its_colour_image():
    env = make_metaworld_env("door-open-v3")
    reset_metaworld_env(env, 3)
    builder = ObservationBuilder(
        env, "door-open-v3", ObservationConfig(depth=True, image_height=H, image_width=W)
    )
    try:
        obs = builder.build()
        _, depth_m = builder.render_rgbd()
    finally:
        builder.close()
        env.close()
    assert "point_cloud" not in obs and set(obs["pixels"]) == {"corner2"}
    assert obs["depth"].dtype == np.uint16 and obs["depth"].shape == (H, W, 1)
    np.testing.assert_array_equal(obs["depth"][..., 0], depth_to_millimetres(builder.to_upright(depth_m)))
    assert depth_to_millimetres(np.array([0.5004, 70.0, np.inf, -1.0])).tolist() == [500, 0, 0, 0]


# --- the calibration file ---------------------------------------------------------------------


def test_calibration_file_round_trip_and_clear_errors(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps({"cameras": {"front": calib().to_dict()}}))
    assert load_calibration(path) == {"front": calib()}
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_calibration(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_calibration(tmp_path / "bad.json")
    with pytest.raises(ValueError, match='must be {"cameras"'):
        parse_calibration({"front": {}})
    with pytest.raises(ValueError, match="camera 'front'.*unexpected keyword"):
        parse_calibration({"cameras": {"front": {**calib().to_dict(), "fov": 1}}})
    skewed = [[1.0, 0.5, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    with pytest.raises(ValueError, match="rigid transform"):
        calib(camera_to_base=skewed)
    with pytest.raises(ValueError, match="must be > 0"):
        calib(fx=-1.0)


# --- the cloud maker and its bad inputs -------------------------------------------------------


def test_the_cloud_is_the_table_and_the_box_in_the_base_frame():
    cloud = DepthCloudMaker({"front": calib()}, settings(num_points=256)).make({"front": table_depth()})
    assert cloud.shape == (256, 3) and cloud.dtype == np.float32
    heights = set(np.round(cloud[:, 2].astype(np.float64), 4).tolist())
    assert heights == {0.0, 0.1}  # the table top and the box's top, seen from 1 m above
    # a pixel's point: u = v = centre -> straight below the camera
    pts = DepthCloudMaker({"front": calib()}, settings()).camera_points("front", table_depth())
    assert np.abs(pts[:, :2]).max() < 1.0 / 50 * (W / 2) + 1e-9


def test_bad_depth_is_a_clear_error_naming_the_camera_and_the_fix():
    maker = DepthCloudMaker({"front": calib()}, settings())
    with pytest.raises(ValueError, match="'front' has no depth in .*covered.*unplugged"):
        maker.make({"front": np.zeros((H, W), np.uint16)})
    with pytest.raises(ValueError, match="'front' has no depth in"):
        maker.make({"front": np.full((H, W), 9000, np.uint16)})  # all beyond depth_max
    nan = table_depth().astype(np.float32)
    nan[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        maker.make({"front": nan})
    with pytest.raises(ValueError, match="32x24 .*calibration 64x48"):
        maker.make({"front": np.ones((24, 32), np.uint16) * 1000})
    with pytest.raises(ValueError, match=r"no depth image for calibrated camera\(s\) \['front'\]"):
        maker.make({"wrist": table_depth()})


def test_a_crop_that_keeps_nothing_gives_zeros_as_the_simulators_do():
    maker = DepthCloudMaker({"front": calib()}, settings(crop_min=[2, 2, 2], crop_max=[3, 3, 3]))
    np.testing.assert_array_equal(maker.make({"front": table_depth()}), np.zeros((64, 3), np.float32))


def test_two_cameras_join_in_name_order_and_zero_pixels_are_dropped():
    right = calib(camera_to_base=[[1.0, 0, 0, 0.5], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])
    maker = DepthCloudMaker({"right": right, "left": calib()}, settings())
    holes = table_depth()
    holes[:, :10] = 0  # no measurement: dropped, never a point at the camera
    a = maker.make({"left": holes, "right": table_depth()})
    b = DepthCloudMaker({"left": calib(), "right": right}, settings()).make(
        {"right": table_depth(), "left": holes}
    )
    np.testing.assert_array_equal(a, b)  # a function of the images, not of the dict's order
    assert np.abs(maker.camera_points("left", holes)[:, 2]).max() < 0.2


def test_rgb_clouds_take_the_registered_colour_image():
    cam = calib(color="front")
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 255
    cloud = DepthCloudMaker({"front": cam}, settings(use_rgb=True)).make(
        {"front": table_depth()}, {"front": rgb}
    )
    assert cloud.shape == (64, 6) and np.all(cloud[:, 3] == 1.0) and np.all(cloud[:, 4:] == 0.0)
    with pytest.raises(ValueError, match="registered colour camera"):
        DepthCloudMaker({"front": calib()}, settings(use_rgb=True))
    with pytest.raises(ValueError, match="float colours must lie in"):
        DepthCloudMaker({"front": cam}, settings(use_rgb=True)).make(
            {"front": table_depth()}, {"front": rgb * 2.0}
        )


# --- the preprocessor step --------------------------------------------------------------------


def step(**kw) -> DepthToPointCloudStep:
    return DepthToPointCloudStep(calibration={"cameras": {"front": calib().to_dict()}},
                                 settings=dataclasses.asdict(settings(**kw)))  # fmt: skip


def test_the_step_reads_every_layout_lerobot_gives_depth_in():
    """A robot (uint16 (B, 1, H, W) through prepare_observation_for_inference), a dataset (float
    (B, T, 1, H, W) millimetres, n_obs_steps frames) and lerobot-eval (float (B, H, W, 1)) give the same
    clouds as the maker, and the depth image leaves the observation."""
    depth = torch.from_numpy(table_depth().astype(np.int32))
    want = torch.from_numpy(DepthCloudMaker({"front": calib()}, settings()).make({"front": table_depth()}))
    key = depth_key("front")
    robot = step().observation(
        {key: depth.to(torch.uint16)[None, None], "observation.state": torch.zeros(1, 4)}
    )
    assert set(robot) == {POINT_CLOUD, "observation.state"} and robot[POINT_CLOUD].shape == (1, 64, 3)
    torch.testing.assert_close(robot[POINT_CLOUD][0], want, rtol=0, atol=0)
    stacked = depth.float()[None, None, None].repeat(2, 2, 1, 1, 1)  # (B=2, T=2, 1, H, W)
    out = step().observation({key: stacked})[POINT_CLOUD]
    assert out.shape == (2, 2, 64, 3) and all(
        torch.equal(out[i, j], want) for i in range(2) for j in range(2)
    )
    env = step().observation({key: depth.float()[None, ..., None]})[POINT_CLOUD]  # (B, H, W, 1)
    torch.testing.assert_close(env[0], want, rtol=0, atol=0)


def test_the_step_passes_a_converted_datasets_cloud_and_names_missing_cameras():
    cloud = torch.rand(2, 64, 3)
    out = step().observation({POINT_CLOUD: cloud, depth_key("front"): torch.zeros(2, 1, H, W)})
    assert set(out) == {POINT_CLOUD} and out[POINT_CLOUD] is cloud
    with pytest.raises(
        ValueError,
        match=r"no \['observation.images.front_depth'\].*present: \['observation.images.wrist_depth'\]",
    ):
        step().observation({depth_key("wrist"): torch.zeros(1, 1, H, W)})


def test_the_step_saves_its_calibration_with_the_pipeline_and_loads_back(tmp_path):
    from lerobot.processor import PolicyProcessorPipeline

    import lerobot_ximitator  # noqa: F401  (registers the step)

    pipe = PolicyProcessorPipeline(steps=[step(num_points=32)], name="policy_preprocessor")
    pipe.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "policy_preprocessor.json").read_text())["steps"][0]
    assert saved["registry_name"] == "ximitator_depth_to_point_cloud"
    assert saved["config"]["calibration"]["cameras"]["front"]["fx"] == 50.0
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    obs = {depth_key("front"): torch.from_numpy(table_depth().astype(np.int32)).to(torch.uint16)[None, None]}
    a = pipe.steps[0].observation(dict(obs))[POINT_CLOUD]
    b = loaded.steps[0].observation(dict(obs))[POINT_CLOUD]
    assert a.shape == (1, 32, 3) and torch.equal(a, b)


def test_realsense_calibration_reads_the_depth_streams_intrinsics_and_unit(monkeypatch):
    """With a stand-in for pyrealsense2's API (no camera here): the fields land where they belong."""
    import sys
    import types

    from lerobot_ximitator.observation.depth import realsense_calibration

    calls = []
    intr = types.SimpleNamespace(width=W, height=H, fx=600.0, fy=601.0, ppx=31.5, ppy=23.5)

    class Pipeline:
        def start(self, config):
            calls.append(("start", config.streams))
            sensor = types.SimpleNamespace(get_depth_scale=lambda: 0.0001)
            device = types.SimpleNamespace(first_depth_sensor=lambda: sensor)
            stream = types.SimpleNamespace(
                as_video_stream_profile=lambda: types.SimpleNamespace(get_intrinsics=lambda: intr)
            )
            return types.SimpleNamespace(get_stream=lambda kind: stream, get_device=lambda: device)

        def stop(self):
            calls.append(("stop",))

    class Config:
        def __init__(self):
            self.streams = []

        def enable_device(self, serial):
            self.streams.append(("device", serial))

        def enable_stream(self, *args):
            self.streams.append(args)

    rs = types.SimpleNamespace(config=Config, pipeline=Pipeline, stream=types.SimpleNamespace(depth="depth"),
                               format=types.SimpleNamespace(z16="z16"))  # fmt: skip
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    pose = calib().camera_to_base
    got = realsense_calibration("123", W, H, 30, pose)
    assert got == CameraCalibration(W, H, 600.0, 601.0, 31.5, 23.5, pose, depth_unit_m=0.0001)
    assert calls == [("start", [("device", "123"), ("depth", W, H, "z16", 30)]), ("stop",)]


def test_pixel_stride_defaults_to_every_pixel_below_480_rows_and_every_other_at_640x480():
    auto = CloudSettings()
    assert (auto.stride(128, 128), auto.stride(479, 640), auto.stride(480, 640), auto.stride(720, 1280)) == (
        1,
        1,
        2,
        3,
    )
    assert CloudSettings(pixel_stride=1).stride(480, 640) == 1
    big = calib(width=640, height=480, cx=319.5, cy=239.5)
    depth = np.full((480, 640), 1000, np.uint16)
    wide = {"crop_min": [-99, -99, -1], "crop_max": [99, 99, 1]}  # keep the whole view
    every_other = DepthCloudMaker({"front": big}, settings(**wide)).camera_points("front", depth)
    every = DepthCloudMaker({"front": big}, settings(pixel_stride=1, **wide)).camera_points("front", depth)
    assert len(every_other) == 240 * 320 and len(every) == 480 * 640
