import torch
from common import make_policy

from lerobot_ximitator.policies.x_dp3.processor_x_dp3 import make_x_dp3_pre_post_processors
from lerobot_ximitator.processing import (
    MIN_TRANSLATION_RANGE,
    adapt_pose_stats,
    find_normalizer,
    reduce_point_cloud_stats,
    unnormalize_pose,
)


def stats():
    return {
        "observation.point_cloud": {"min": torch.tensor([[-1.0, 0, 0], [0, -2, 0]]), "max": torch.tensor([[1.0, 1, 1], [0, 0, 3]])},
        "observation.state": {"min": torch.zeros(4), "max": torch.ones(4)},
        "observation.object_pose": {
            "min": torch.tensor([0.1, 0.2, 0.3, -0.5, -0.5, 0, -1, 0, 0]),
            "max": torch.tensor([0.5, 0.2, 0.4, 0.9, 0.5, 0, 0, 1, 0]),
        },
        "action": {"min": -torch.ones(4), "max": torch.ones(4)},
    }


def test_point_cloud_stats_are_pooled_over_points():
    s = reduce_point_cloud_stats(stats()["observation.point_cloud"])
    assert s["min"].tolist() == [-1, -2, 0] and s["max"].tolist() == [1, 1, 3]
    assert reduce_point_cloud_stats(s)["min"].tolist() == [-1, -2, 0]  # idempotent


def test_pose_rotation_normalisation_is_identity_and_translation_range_is_floored():
    s = adapt_pose_stats(stats()["observation.object_pose"])
    assert s["min"][3:].tolist() == [-1] * 6 and s["max"][3:].tolist() == [1] * 6
    assert torch.allclose(s["max"][1] - s["min"][1], torch.tensor(MIN_TRANSLATION_RANGE))  # static y axis
    assert torch.allclose(s["min"][0], torch.tensor(0.1)) and torch.allclose(s["max"][0], torch.tensor(0.5))


def test_x_dp3_processors_normalise_pose_keep_rotation_and_round_trip_through_disk(tmp_path):
    policy = make_policy("x_dp3")
    pre, post = make_x_dp3_pre_post_processors(policy.config, stats())
    names = [type(s).__name__ for s in pre.steps]
    assert names[:3] == ["RenameObservationsProcessorStep", "AddBatchDimensionProcessorStep", "DeviceProcessorStep"]
    pose = torch.tensor([[0.3, 0.2, 0.35, 0.6, 0.8, 0.0, -0.8, 0.6, 0.0]])
    batch = {"observation.object_pose": pose.clone(), "observation.point_cloud": torch.zeros(1, 2, 3), "observation.state": torch.zeros(1, 4)}
    out = pre(batch)
    normed = out["observation.object_pose"]
    assert torch.allclose(normed[0, 3:], pose[0, 3:])  # rotation columns untouched
    assert torch.allclose(normed[0, 0], torch.tensor(0.0), atol=1e-6)  # middle of [0.1, 0.5]
    assert torch.allclose(unnormalize_pose(pre, normed), pose, atol=1e-6)
    assert torch.allclose(out["observation.point_cloud"][0, 0], torch.tensor([0.0, 1 / 3, -1.0]), atol=1e-6)

    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    from lerobot.policies.factory import make_pre_post_processors

    pre2, post2 = make_pre_post_processors(policy.config, pretrained_path=str(tmp_path))
    assert torch.equal(pre2(batch)["observation.object_pose"], normed)
    stats2 = find_normalizer(pre2)._tensor_stats["observation.object_pose"]
    assert torch.equal(stats2["min"], find_normalizer(pre)._tensor_stats["observation.object_pose"]["min"])
    action = torch.tensor([[0.5, -0.5, 0.0, 1.0]])
    assert torch.allclose(post2(action), post(action))
    # lerobot-eval overrides these two steps by name when it loads the processors
    make_pre_post_processors(
        policy.config, pretrained_path=str(tmp_path),
        preprocessor_overrides={"device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}},
    )  # fmt: skip
