import pytest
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
        "observation.point_cloud": {
            "min": torch.tensor([[-1.0, 0, 0], [0, -2, 0]]),
            "max": torch.tensor([[1.0, 1, 1], [0, 0, 3]]),
        },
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
    assert names[:3] == [
        "RenameObservationsProcessorStep",
        "AddBatchDimensionProcessorStep",
        "DeviceProcessorStep",
    ]
    pose = torch.tensor([[0.3, 0.2, 0.35, 0.6, 0.8, 0.0, -0.8, 0.6, 0.0]])
    batch = {
        "observation.object_pose": pose.clone(),
        "observation.point_cloud": torch.zeros(1, 2, 3),
        "observation.state": torch.zeros(1, 4),
    }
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


# --- the adaptation survives device/dtype moves, saving, loading and fine-tuning overrides -----------


def _assert_adapted(pose_stats: dict, where: str) -> None:
    lo, hi = pose_stats["min"].float().cpu(), pose_stats["max"].float().cpu()
    assert lo[3:].tolist() == [-1.0] * 6 and hi[3:].tolist() == [1.0] * 6, (
        f"{where}: rotation stats {lo}, {hi}"
    )
    assert torch.allclose(hi[1] - lo[1], torch.tensor(MIN_TRANSLATION_RANGE)), (
        f"{where}: translation floor lost"
    )


def test_adaptation_survives_float64_input_and_explicit_to(tmp_path):
    """LeRobot's normaliser rebuilds its tensors from `stats` on every device/dtype change (`to()`)."""
    policy = make_policy("x_dp3")
    pre, post = make_x_dp3_pre_post_processors(policy.config, stats())
    normalizer = find_normalizer(pre)
    assert str(normalizer.device) == policy.config.device  # built on the policy's device
    batch = {
        "observation.object_pose": torch.tensor(
            [[0.3, 0.2, 0.35, 0.6, 0.8, 0.0, -0.8, 0.6, 0.0]], dtype=torch.float64
        ),
        "observation.point_cloud": torch.zeros(1, 2, 3, dtype=torch.float64),
        "observation.state": torch.zeros(1, 4, dtype=torch.float64),
    }
    out = pre(batch)  # float64 input: LeRobot moves the stats to float64 through to()
    assert normalizer._tensor_stats["observation.object_pose"]["min"].dtype == torch.float64
    _assert_adapted(normalizer._tensor_stats["observation.object_pose"], "after a float64 batch")
    assert torch.allclose(out["observation.object_pose"][0, 3:], batch["observation.object_pose"][0, 3:])
    assert normalizer._tensor_stats["observation.point_cloud"]["min"].shape == (
        3,
    )  # still pooled over points
    normalizer.to(device="cpu", dtype=torch.float32)
    _assert_adapted(normalizer._tensor_stats["observation.object_pose"], "after to()")
    saved = normalizer.state_dict()
    _assert_adapted(
        {"min": saved["observation.object_pose.min"], "max": saved["observation.object_pose.max"]},
        "state_dict",
    )

    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    from lerobot.policies.factory import make_pre_post_processors

    pre2, _ = make_pre_post_processors(policy.config, pretrained_path=str(tmp_path))
    loaded = find_normalizer(pre2)
    _assert_adapted(loaded._tensor_stats["observation.object_pose"], "from_pretrained")
    loaded.to(dtype=torch.float64)
    _assert_adapted(loaded._tensor_stats["observation.object_pose"], "from_pretrained, then to()")


def test_fine_tuning_override_goes_through_the_adaptation(tmp_path):
    """lerobot-train --policy.path overrides `normalizer_processor` with the new dataset's raw stats and
    with features = the policy's inputs and outputs (no pose): both must reach our step, adapted."""
    policy = make_policy("x_dp3")
    pre, post = make_x_dp3_pre_post_processors(policy.config, stats())
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    new = stats()
    new["observation.object_pose"] = {
        "min": torch.tensor([1.0, 2.0, 3.0] + [-0.2] * 6),
        "max": torch.tensor([1.5, 2.0, 3.5] + [0.3] * 6),
    }
    from lerobot.policies.factory import make_pre_post_processors

    cfg = policy.config
    pre2, _ = make_pre_post_processors(
        cfg, pretrained_path=str(tmp_path),
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "normalizer_processor": {"features": {**cfg.input_features, **cfg.output_features}, "norm_map": cfg.normalization_mapping, "stats": new},
            "rename_observations_processor": {"rename_map": {}},
        },
        postprocessor_overrides={"unnormalizer_processor": {"features": cfg.output_features, "norm_map": cfg.normalization_mapping, "stats": new}},
    )  # fmt: skip
    normalizer = find_normalizer(pre2)
    assert "observation.object_pose" in normalizer.features  # the pose target survives the features override
    pose = normalizer._tensor_stats["observation.object_pose"]
    _assert_adapted(pose, "fine-tuning override")
    assert torch.allclose(pose["min"][[0, 2]], torch.tensor([1.0, 3.0])) and torch.allclose(
        pose["max"][[0, 2]], torch.tensor([1.5, 3.5])
    )


def test_lerobot_processor_loader_is_compatible():
    from lerobot_ximitator.processing import check_lerobot_processor_compatibility

    check_lerobot_processor_compatibility()


@pytest.mark.parametrize("order", ["processors_first", "policy_first"])
def test_processors_and_policy_build_in_either_order(order):
    """LeRobot builds processors and policy in either order once a config's features are set."""
    from common import features
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config

    cfg = XDP3Config(
        input_features=features(9),
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
        device="cpu",
    )
    if order == "processors_first":
        pre, _ = make_pre_post_processors(cfg, dataset_stats=stats())
        policy = get_policy_class("x_dp3")(cfg)
    else:
        policy = get_policy_class("x_dp3")(cfg)
        pre, _ = make_pre_post_processors(cfg, dataset_stats=stats())
    assert policy.config.pose_dim == 9 and "observation.object_pose" not in cfg.input_features
    assert "observation.object_pose" in find_normalizer(pre).features
