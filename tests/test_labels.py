"""The pose labeller's parts against known poses: markers, gap filling, depth tracking, bad input.

Scenes here are drawn without a simulator (a plane's depth, a box's visible surface), so every pose is
known exactly; tests/test_labels_e2e.py runs the command on simulator recordings.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lerobot_ximitator.labels.markers import MarkerEstimator, edge_axis_deg, parse_markers
from lerobot_ximitator.labels.tracking import DepthTracker, TrackSettings, load_object_model, model_from_mesh
from lerobot_ximitator.labels.trajectory import LabelGapError, fill_gaps, smooth
from lerobot_ximitator.observation.camera import Intrinsics
from lerobot_ximitator.observation.depth import CameraCalibration
from lerobot_ximitator.observation.sticker import draw_sticker, marker_image, sticker_side_m
from lerobot_ximitator.pose import transform_errors_np

K = Intrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
CAM_TO_BASE = np.eye(4)
CAM_TO_BASE[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # looking down at the table
CAM_TO_BASE[:3, 3] = [0.0, 0.0, 0.8]


def transform(rotvec=(0, 0, 0), t=(0, 0, 0)) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    out[:3, 3] = t
    return out


def calibration(cam_to_base: np.ndarray = CAM_TO_BASE, name: str = "cam") -> dict[str, CameraCalibration]:
    return {
        name: CameraCalibration(K.width, K.height, K.fx, K.fy, K.cx, K.cy, cam_to_base.tolist(), 0.001, name)
    }


def plane_depth(marker_to_base: np.ndarray, cam_to_base: np.ndarray = CAM_TO_BASE) -> np.ndarray:
    """Depth (m) of the infinite plane through the marker, seen by the test camera."""
    cam = np.linalg.inv(cam_to_base) @ marker_to_base
    n, p = cam[:3, 2], cam[:3, 3]
    rays = K.rays().reshape(K.height, K.width, 3)
    return (n @ p) / (rays @ n)


def scene_with_marker(
    marker_to_base: np.ndarray, size_m: float = 0.05, cam_to_base: np.ndarray = CAM_TO_BASE
) -> tuple[np.ndarray, np.ndarray]:
    depth = plane_depth(marker_to_base, cam_to_base)
    grey = np.full((K.height, K.width, 3), 90, np.uint8)
    image, shown = draw_sticker(grey, depth, K, cam_to_base, marker_to_base, marker_image("DICT_4X4_50", 3),
                                sticker_side_m("DICT_4X4_50", size_m))  # fmt: skip
    assert shown > 100
    return image, np.rint(depth * 1000).astype(np.uint16)


MARKER_ON_OBJECT = transform((0.0, 0.0, 0.3), (0.03, -0.02, 0.025))  # the marker sits off the object's origin


def markers(size_m: float = 0.05, marker_to_object: np.ndarray = MARKER_ON_OBJECT):
    return parse_markers({"dictionary": "DICT_4X4_50",
                          "objects": [{"marker_id": 3, "size_m": size_m, "marker_to_object": marker_to_object.tolist()}]})  # fmt: skip


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0])
def test_marker_pose_matches_the_drawn_one(tilt_deg: float) -> None:
    obj = transform(np.deg2rad([tilt_deg, 10.0, 20.0]) * [1, 1, 1], (0.05, 0.04, 0.02))
    image, depth_mm = scene_with_marker(obj @ MARKER_ON_OBJECT)
    est = MarkerEstimator(markers(), calibration())
    corners_only = est.estimate({"cam": image})[0]
    with_depth = est.estimate({"cam": image}, depths={"cam": depth_mm})[0]
    # from the corners alone the distance is the least sure: 0.1 pixel on this 37-pixel marker 0.8 m away is
    # 2 mm along the view (and `auto` refines them with `subpix` there, `contour` where depth places it)
    for seen, mm, deg in ((corners_only, 4.0, 1.0), (with_depth, 1.0, 0.5)):
        assert seen is not None and seen.cameras == ["cam"]
        err_m, err_deg = transform_errors_np(seen.pose, obj)
        assert err_m * 1000 < mm and err_deg < deg, (err_m, err_deg)
    # the pose is the object's, not the marker's: a file that forgets where the marker sits is 3.6 cm off
    wrong = MarkerEstimator(markers(marker_to_object=np.eye(4)), calibration()).estimate({"cam": image})[0]
    assert transform_errors_np(wrong.pose, obj)[0] > 0.03
    # the size scales the distance from the corners alone: a file that says 4 instead of 5 cm is off
    small = MarkerEstimator(markers(size_m=0.04), calibration()).estimate({"cam": image})[0]
    assert transform_errors_np(small.pose, obj)[0] > 0.05


def test_depth_fixes_a_small_marker() -> None:
    """A 2 cm marker 0.8 m away is 11-15 pixels across: from its corners alone it is placed centimetres off
    (a quarter pixel of corner error is 2% of its size, and IPPE's mirrored pose wins at some angles);
    the depth on it gives its plane, and that plane picks the right one of IPPE's two poses. Over eleven
    tilts from 0 to 50 degrees, since on one pose alone a pixel's luck decides the angle."""
    rng = np.random.default_rng(0)
    errors = {"corners": [], "depth": []}
    for tilt_deg in np.linspace(0.0, 50.0, 11):
        obj = transform(np.deg2rad([tilt_deg, 10.0, rng.uniform(0, 360)]), (0.05, 0.04, 0.02))
        image, depth_mm = scene_with_marker(obj @ MARKER_ON_OBJECT, 0.02)
        est = MarkerEstimator(markers(0.02), calibration())
        corners_only = est.estimate({"cam": image})[0]
        with_depth = est.estimate({"cam": image}, depths={"cam": depth_mm})[0]
        assert with_depth is not None, tilt_deg
        errors["depth"].append(transform_errors_np(with_depth.pose, obj))
        if corners_only is not None:
            errors["corners"].append(transform_errors_np(corners_only.pose, obj))
    corners_m, _ = np.median(errors["corners"], axis=0)
    depth_m, depth_deg = np.median(errors["depth"], axis=0)
    assert corners_m > 0.01, errors["corners"]
    # measured: 0.4 mm / 0.6 deg median with `contour` corners (with `subpix`, 1.1 mm / 1.7 deg)
    assert depth_m < 0.001 and depth_deg < 1.2, errors["depth"]
    assert np.max(errors["depth"], axis=0)[0] < 0.003, errors["depth"]


def test_edge_axis_deg_is_the_nearest_edge_s_angle_to_a_pixel_row_or_column() -> None:
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    for turn_deg in (0.0, 3.0, 30.0, 45.0, 87.0, 120.0):
        c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
        turned = square @ np.array([[c, s], [-s, c]])
        expected = min(turn_deg % 90.0, 90.0 - turn_deg % 90.0)
        assert edge_axis_deg(turned) == pytest.approx(expected, abs=1e-9), turn_deg


@pytest.mark.parametrize("turn_deg, refinement", [(0.0, "subpix"), (2.0, "subpix"), (25.0, "contour")])
def test_auto_corners_are_contour_s_unless_an_edge_lies_along_the_pixel_grid(turn_deg, refinement) -> None:
    """``contour`` fits lines to an edge's pixel coordinates, so an edge along a pixel column snaps to it
    (MetaWorld's upright door: 1.3 degrees against subpix's 0.5). ``auto`` takes subpix's corners there,
    contour's elsewhere, and subpix's in any camera without depth."""
    marker = transform(np.deg2rad([20.0, 0.0, turn_deg]), (0.02, 0.01, 0.0))
    image, _ = scene_with_marker(marker, 0.03)
    grey = image[..., 0]
    est = MarkerEstimator(markers(0.03), calibration())
    by = {name: est._detectors[name].detectMarkers(grey)[0][0] for name in ("subpix", "contour")}
    assert np.abs(by["subpix"] - by["contour"]).max() > 0.05  # the two refinements differ on this image
    with_depth, ids = est._detect(grey, with_depth=True)
    assert ids == [3]
    np.testing.assert_array_equal(with_depth[0], by[refinement])
    without_depth, _ = est._detect(grey, with_depth=False)
    np.testing.assert_array_equal(without_depth[0], by["subpix"])


def test_the_sticker_covers_each_pixel_by_the_area_it_overlaps() -> None:
    """A camera's pixel integrates the light over its area: a square from x = 10.25 to 20.25 (pixel centres
    at integers, pixel 10 spans 9.5-10.5) covers a quarter of pixel 10's column and three quarters of
    pixel 20's. Drawn with one sample per pixel, its edges snap to the pixel grid."""
    from lerobot_ximitator.observation.sticker import _warp_supersampled

    white = np.full((64, 64), 255, np.uint8)
    corners = np.array([[10.25, 5.25], [20.25, 5.25], [20.25, 15.25], [10.25, 15.25]])
    value, cover = _warp_supersampled(white, corners, 32, 24, supersample=8)
    np.testing.assert_allclose(cover[10, [9, 10, 15, 20, 21]], [0.0, 0.25, 1.0, 0.75, 0.0], atol=0.02)
    np.testing.assert_allclose(cover[[4, 5, 10, 15, 16], 15], [0.0, 0.25, 1.0, 0.75, 0.0], atol=0.02)
    np.testing.assert_allclose(value, 255 * cover, atol=0.5)  # premultiplied by the coverage
    assert abs(cover.sum() - 100.0) < 0.5  # the square's area, 10 x 10 pixels


def test_a_nan_or_edge_on_corner_pose_is_not_a_label() -> None:
    """IPPE returns a NaN second pose for a marker seen nearly edge-on; NaN passes every `>` check, so it
    must be dropped before them, and a corner pose whose x axis is the depth plane's normal names no
    in-plane angle."""
    from lerobot_ximitator.labels.markers import refine_with_depth

    obj = transform(np.deg2rad([20.0, 10.0, 20.0]), (0.05, 0.04, 0.02))
    marker_in_cam = np.linalg.inv(CAM_TO_BASE) @ obj @ MARKER_ON_OBJECT
    _, depth_mm = scene_with_marker(obj @ MARKER_ON_OBJECT)
    cal = calibration()["cam"]
    corners = np.array([[-0.025, 0.025, 0], [0.025, 0.025, 0], [0.025, -0.025, 0], [-0.025, -0.025, 0]])
    cam_pts = corners @ marker_in_cam[:3, :3].T + marker_in_cam[:3, 3]
    px = np.stack(
        [K.fx * cam_pts[:, 0] / cam_pts[:, 2] + K.cx, K.fy * cam_pts[:, 1] / cam_pts[:, 2] + K.cy], 1
    )
    nan_pose = np.full((4, 4), np.nan)
    good = refine_with_depth([nan_pose, marker_in_cam], px, depth_mm, cal)
    assert good is not None and np.isfinite(good).all()
    assert transform_errors_np(good, marker_in_cam)[1] < 0.5
    edge_on = marker_in_cam.copy()
    edge_on[:3, :3] = (
        marker_in_cam[:3, :3] @ Rotation.from_euler("y", 90, degrees=True).as_matrix()
    )  # x -> normal
    assert refine_with_depth([edge_on], px, depth_mm, cal) is None
    with pytest.raises(ValueError, match="corner_refinement"):
        MarkerEstimator(markers(), calibration(), corner_refinement="sub-pixel")


def test_the_estimator_drops_a_nan_pose_from_ippe(monkeypatch) -> None:
    import cv2

    real = cv2.solvePnPGeneric

    def with_a_nan_first(*args, **kwargs):
        n, rvecs, tvecs, errs = real(*args, **kwargs)
        nan = np.full((3, 1), np.nan)
        return n + 1, (nan, *rvecs), (nan, *tvecs), np.vstack([[[np.nan]], np.asarray(errs).reshape(-1, 1)])

    monkeypatch.setattr(cv2, "solvePnPGeneric", with_a_nan_first)
    obj = transform(np.deg2rad([20.0, 10.0, 20.0]), (0.05, 0.04, 0.02))
    image, depth_mm = scene_with_marker(obj @ MARKER_ON_OBJECT)
    est = MarkerEstimator(markers(), calibration())
    for depths in (None, {"cam": depth_mm}):
        seen = est.estimate({"cam": image}, depths=depths)[0]
        assert seen is not None and np.isfinite(seen.pose).all() and np.isfinite(seen.reprojection_px)
        assert transform_errors_np(seen.pose, obj)[0] < 0.005


def test_two_cameras_are_fused_and_one_is_enough() -> None:
    obj = transform(np.deg2rad([20.0, 10.0, 20.0]), (0.05, 0.04, 0.02))
    side = (
        transform(np.deg2rad([0.0, 35.0, 0.0]), (0.3, 0.0, 0.0)) @ CAM_TO_BASE
    )  # a second camera, to the side
    views = {
        "top": scene_with_marker(obj @ MARKER_ON_OBJECT),
        "side": scene_with_marker(obj @ MARKER_ON_OBJECT, cam_to_base=side),
    }
    est = MarkerEstimator(markers(), {**calibration(name="top"), **calibration(side, "side")})
    both = est.estimate({n: v[0] for n, v in views.items()}, depths={n: v[1] for n, v in views.items()})[0]
    assert sorted(both.cameras) == ["side", "top"]
    err_m, err_deg = transform_errors_np(both.pose, obj)
    assert err_m < 0.0015 and err_deg < 1.0, (err_m, err_deg)
    blank = np.full((480, 640, 3), 90, np.uint8)  # the marker out of one camera's view
    one = est.estimate({"top": blank, "side": views["side"][0]}, depths={"side": views["side"][1]})[0]
    assert one.cameras == ["side"] and transform_errors_np(one.pose, obj)[0] < 0.002
    # a camera whose calibration is wrong by 2 cm moves the fused pose (each view counts)
    wrong = transform(t=(0.02, 0.0, 0.0)) @ side
    bad = MarkerEstimator(markers(), {**calibration(name="top"), **calibration(wrong, "side")})
    fused = bad.estimate({n: v[0] for n, v in views.items()})[0]
    assert transform_errors_np(fused.pose, obj)[0] > 0.004


def test_marker_hidden_or_another_id_is_not_seen() -> None:
    obj = transform((0, 0, 0), (0.0, 0.0, 0.02))
    image, depth_mm = scene_with_marker(obj @ MARKER_ON_OBJECT)
    other = parse_markers({"objects": [{"marker_id": 4, "size_m": 0.05}]})
    assert MarkerEstimator(other, calibration()).estimate({"cam": image}) == [None]
    # something nearer than the sticker (a gripper over it) hides it in the image
    depth = plane_depth(obj @ MARKER_ON_OBJECT)
    depth[:, :] = 0.3
    hidden, shown = draw_sticker(np.full((480, 640, 3), 90, np.uint8), depth, K, CAM_TO_BASE, obj @ MARKER_ON_OBJECT,
                                 marker_image("DICT_4X4_50", 3), sticker_side_m("DICT_4X4_50", 0.05))  # fmt: skip
    assert shown == 0 and MarkerEstimator(markers(), calibration()).estimate({"cam": hidden}) == [None]
    with pytest.raises(ValueError, match="calibration 640x480"):
        MarkerEstimator(markers(), calibration()).estimate({"cam": image[:240]})


@pytest.mark.parametrize(
    "entry, match",
    [({"marker_id": 1}, "size_m"), ({"marker_id": 1, "size_m": 40}, "metres"),
     ({"marker_id": 1, "size_m": 0.04, "marker_to_object": np.diag([1, 1, -1, 1]).tolist()}, "rigid")],
)  # fmt: skip
def test_markers_file_errors(entry: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_markers({"objects": [entry]})
    with pytest.raises(ValueError, match="unknown marker dictionary"):
        parse_markers({"dictionary": "DICT_5X5", "objects": [{"marker_id": 1, "size_m": 0.04}]})


def _rotating(n: int) -> np.ndarray:
    return np.stack([transform((0, 0, 0.05 * t), (0.01 * t, 0.0, 0.1)) for t in range(n)])


def test_fill_gaps_interpolates_holds_and_refuses() -> None:
    truth = _rotating(12)
    good = np.ones(12, bool)
    good[[0, 4, 5, 6, 11]] = False
    track = truth.copy()
    track[~good] = np.eye(4)  # what a failed frame holds: nothing to trust
    filled = fill_gaps(track, good, max_gap=3)
    # constant motion: SE(3) interpolation over the gap gives it back exactly
    err_m, err_deg = transform_errors_np(filled.poses[4:7], truth[4:7])
    assert err_m.max() < 1e-9 and err_deg.max() < 1e-6
    assert filled.source[4:7] == ["interpolated"] * 3 and filled.source[0] == filled.source[11] == "held"
    np.testing.assert_allclose(filled.poses[0], truth[1])
    assert filled.gaps == [(0, 0), (4, 6), (11, 11)]
    with pytest.raises(LabelGapError, match=r"frames 4-6 have no pose"):
        fill_gaps(track, good, max_gap=2)
    with pytest.raises(LabelGapError, match="no frame has a pose"):
        fill_gaps(track, np.zeros(12, bool), max_gap=100)


def test_smoothing_keeps_a_steady_motion_and_averages_noise() -> None:
    truth = _rotating(30)
    rng = np.random.default_rng(0)
    noisy = truth.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.002, (30, 3))
    good = np.ones(30, bool)
    smoothed = smooth(noisy, good, 7)
    inner = slice(3, 27)  # a centred window biases nothing where it is whole
    raw_err = transform_errors_np(noisy[inner], truth[inner])[0].mean()
    assert transform_errors_np(smoothed[inner], truth[inner])[0].mean() < 0.6 * raw_err
    np.testing.assert_allclose(smooth(truth, good, 7)[inner], truth[inner], atol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        smooth(truth, good, 4)


BOX = (0.08, 0.05, 0.04)


def box_model():
    import trimesh

    return model_from_mesh(trimesh.creation.box(extents=BOX), "box", 3000)


def box_scene(pose: np.ndarray, table: bool = True) -> np.ndarray:
    """What the camera above sees: the box's faces that look at it, and the table around it."""
    import trimesh

    mesh = trimesh.creation.box(extents=BOX)
    pts, faces = trimesh.sample.sample_surface_even(mesh, 20000, seed=1)
    normals = mesh.face_normals[faces] @ pose[:3, :3].T
    pts = pts @ pose[:3, :3].T + pose[:3, 3]
    visible = np.einsum("ij,ij->i", normals, CAM_TO_BASE[:3, 3] - pts) > 0
    parts = [pts[visible]]
    if table:
        g = np.stack(np.meshgrid(np.linspace(-0.3, 0.3, 150), np.linspace(-0.3, 0.3, 150)), -1).reshape(-1, 2)
        parts.append(np.column_stack([g, np.zeros(len(g))]))
    return np.concatenate(parts)


def test_tracker_converges_from_a_near_start_and_flags_bad_ones() -> None:
    truth = transform((0.0, 0.0, 0.4), (0.02, -0.03, BOX[2] / 2))
    scene = box_scene(truth)
    tracker = DepthTracker(box_model(), [(CAM_TO_BASE, K)], TrackSettings())
    start = truth @ transform((0.0, 0.0, np.deg2rad(4.0)), (0.006, -0.004, 0.003))
    pose, q = tracker.step(scene, start)
    err_m, err_deg = transform_errors_np(pose, truth)
    assert q.ok, q.reason
    assert err_m < 0.001 and err_deg < 0.5
    assert q.coverage > 0.8
    # a start 10 cm off finds the table under the model, which fits but leaves the model's top unseen
    far, q_far = DepthTracker(box_model(), [(CAM_TO_BASE, K)]).step(
        scene, truth @ transform(t=(0.1, 0.0, 0.0))
    )
    assert not q_far.ok, (q_far, transform_errors_np(far, truth))
    # the object gone from the view: flagged, never a pose invented from the table
    _, q_gone = tracker.step(box_scene(truth, table=True)[len(box_scene(truth, table=False)) :], truth)
    assert not q_gone.ok and ("out of view" in q_gone.reason or "covers" in q_gone.reason)


def test_a_partly_hidden_object_needs_a_marker_to_be_trusted() -> None:
    """With under half its visible side in view, a fit can slide along what is left: kept only where a
    marker confirms the frame (the labeller's ``confirmed``), flagged otherwise."""
    truth = transform((0.0, 0.0, 0.4), (0.02, -0.03, BOX[2] / 2))
    box_only = box_scene(truth, table=False)
    along = (box_only - truth[:3, 3]) @ truth[:3, 0]  # the box's long axis
    scene = np.concatenate([box_only[along < -0.012], box_scene(truth)[len(box_only) :]])  # the rest hidden
    tracker = DepthTracker(box_model(), [(CAM_TO_BASE, K)], TrackSettings())
    _, q_confirmed = tracker.step(scene, truth, confirmed=True)
    assert q_confirmed.ok, q_confirmed.reason
    s = TrackSettings()
    assert s.min_coverage <= q_confirmed.coverage < s.min_coverage_unconfirmed, q_confirmed.coverage
    _, q_alone = tracker.step(scene, truth)
    assert not q_alone.ok and "no marker to confirm" in q_alone.reason, q_alone


def test_mesh_units_are_checked(tmp_path) -> None:
    import trimesh

    mesh = trimesh.creation.box(extents=[80.0, 50.0, 40.0])  # millimetres, as CAD exports them
    path = tmp_path / "box.stl"
    mesh.export(path)
    with pytest.raises(ValueError, match="mesh_unit_m.*0.001"):
        load_object_model(path)
    model = load_object_model(path, unit_m=0.001)
    np.testing.assert_allclose(model.points.max(0) - model.points.min(0), BOX, atol=1e-3)


def test_dropping_refused_episodes_keeps_the_others_rows_in_order(tmp_path) -> None:
    """--drop_refused: the copy lacks the refused episodes, and each kept frame keeps its own label."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tiny_dataset import make_tiny_dataset

    from lerobot_ximitator.labels.refused import drop_episodes

    make_tiny_dataset(tmp_path / "ds", num_episodes=3, episode_length=6)
    ds = LeRobotDataset("local/tiny", root=tmp_path / "ds")
    labels = np.arange(ds.meta.total_frames, dtype=np.float32)[:, None].repeat(9, 1)  # row i holds i
    kept, kept_labels = drop_episodes(ds, labels, [1], tmp_path / "kept", "local/kept")
    assert kept.meta.total_episodes == 2 and kept.meta.total_frames == 12
    assert kept_labels[:, 0].tolist() == [*range(0, 6), *range(12, 18)]  # episodes 0 and 2, not 1
    state = np.stack(ds.hf_dataset.with_format("numpy")["observation.state"])
    kept_state = np.stack(kept.hf_dataset.with_format("numpy")["observation.state"])
    np.testing.assert_array_equal(kept_state, state[kept_labels[:, 0].astype(int)])


def test_the_sidecar_forgets_the_dropped_episodes() -> None:
    from lerobot_ximitator.labels.refused import without_episodes

    sidecar = {"fps": 25, "kept": {"push": 3}, "episodes": [
        {"episode_index": i, "task": "push", "seed": 10 + i} for i in range(3)]}  # fmt: skip
    out = without_episodes(sidecar, [1])
    assert out["episodes"] == [{"episode_index": 0, "task": "push", "seed": 10},
                               {"episode_index": 1, "task": "push", "seed": 12}]  # fmt: skip
    assert out["kept"] == {"push": 2} and out["fps"] == 25 and len(sidecar["episodes"]) == 3
