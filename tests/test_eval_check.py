"""lerobot-eval refuses a checkpoint that does not fit its env before the policy is made (eval_check).

Configs are built directly (no training): what is checked is the comparison of a checkpoint config's
features and settings with an env config's, and that the wrapped ``make_policy`` runs it first.
"""

from __future__ import annotations

import pytest
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import AlohaEnv, MetaworldEnv
from lerobot.policies.act.configuration_act import ACTConfig

import lerobot_ximitator  # noqa: F401  (installs the check)
from lerobot_ximitator import eval_check
from lerobot_ximitator.envs.x_metaworld_config import XMetaWorldEnvConfig
from lerobot_ximitator.envs.x_robotics_config import XFetchEnvConfig
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.policies.x_act.configuration_x_act import XACTConfig
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config

ACTION4 = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(4,))}


def visual(h: int, w: int) -> PolicyFeature:
    return PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w))


def state(n: int) -> PolicyFeature:
    return PolicyFeature(type=FeatureType.STATE, shape=(n,))


def checkpoint(config, inputs, outputs=ACTION4, **fields):
    """A config as lerobot-eval reads it from a checkpoint's config.json (features as trained)."""
    config.input_features, config.output_features = dict(inputs), dict(outputs)
    config.pretrained_path = "/some/checkpoint"
    for key, value in fields.items():
        setattr(config, key, value)
    return config


def lerobot_metaworld_x_act() -> XACTConfig:
    """x_act as trained on a `lerobot-ximitator-record --env=lerobot_metaworld` recording."""
    return checkpoint(
        XACTConfig(), {"observation.image": visual(480, 480), "observation.state": state(4)},
        dataset_env_type="metaworld",
    )  # fmt: skip


def x_metaworld_x_dp3(obs: ObservationConfig) -> XDP3Config:
    cloud = PolicyFeature(type=FeatureType.STATE, shape=(obs.num_points, obs.point_dim))
    return checkpoint(
        XDP3Config(), {"observation.point_cloud": cloud, "observation.state": state(obs.state_dim)},
        observation_settings=obs.to_dict(), dataset_env_type="x_metaworld",
    )  # fmt: skip


def test_a_lerobot_layout_checkpoint_fits_lerobots_metaworld_env():
    assert eval_check.fit_differences(lerobot_metaworld_x_act(), MetaworldEnv(task="metaworld-push-v3")) == []


def test_each_differing_feature_is_listed_with_both_shapes():
    diffs = eval_check.fit_differences(lerobot_metaworld_x_act(), AlohaEnv(task="AlohaTransferCube-v0"))
    assert diffs == [
        "observation.image: trained on (3, 480, 480), the env does not give it (it gives observation.state "
        "(14,), observation.images.top (3, 480, 640))",
        "observation.state: trained on (4,), the env gives (14,)",
        "action: trained on (4,), the env takes (14,)",
    ]


def test_an_aloha_resolution_the_checkpoint_was_not_trained_on_is_named():
    aloha = checkpoint(
        XACTConfig(), {"observation.images.top": visual(240, 320), "observation.state": state(14)},
        {"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
    )  # fmt: skip
    env = AlohaEnv(task="AlohaTransferCube-v0", observation_height=240, observation_width=320)
    assert eval_check.fit_differences(aloha, env) == []
    env = AlohaEnv(task="AlohaTransferCube-v0")
    assert eval_check.fit_differences(aloha, env) == [
        "observation.images.top: trained on (3, 240, 320), the env gives (3, 480, 640)"
    ]


def test_ours_against_each_other_lists_features_and_settings():
    """The issue's case: an x_dp3 from an x_metaworld recording evaluated in x_fetch."""
    trained = x_metaworld_x_dp3(ObservationConfig())
    with pytest.raises(eval_check.CheckpointEnvMismatch) as caught:
        eval_check.check_checkpoint_fits_env(trained, XFetchEnvConfig(task="push"))
    message = str(caught.value)
    assert "this x_dp3 checkpoint does not fit --env.type=x_fetch (--env.task=push):" in message
    assert "observation.state: trained on (9,), the env gives (5,)" in message
    assert "--env.obs.state: trained with 'tcp_fingers', env has 'fetch_gripper'" in message
    assert "It was trained on a recording of --env.type=x_metaworld." in message
    assert "Evaluate it in --env.type=x_metaworld" in message


def test_same_shapes_other_settings_are_caught_and_can_be_waived():
    trained = x_metaworld_x_dp3(ObservationConfig())
    env = XMetaWorldEnvConfig(task="reach-v3", obs=ObservationConfig(crop_max=(0.55, 1.05, 0.3)))
    assert eval_check.fit_differences(trained, env) == [
        "--env.obs.crop_max: trained with [0.55, 1.05, 0.6], env has [0.55, 1.05, 0.3]"
    ]
    trained.check_observation_settings = False
    assert eval_check.fit_differences(trained, env) == []


def test_a_rename_map_is_applied_before_comparing():
    renamed = checkpoint(
        XACTConfig(), {"observation.images.cam": visual(480, 480), "observation.state": state(4)}
    )
    env = MetaworldEnv(task="metaworld-push-v3")
    assert eval_check.fit_differences(renamed, env, {"observation.image": "observation.images.cam"}) == []
    assert (
        "observation.images.cam: trained on (3, 480, 480), the env does not give it"
        in (eval_check.fit_differences(renamed, env)[0])
    )


def test_a_depth_cloud_policy_needs_the_depth_cameras_not_a_cloud():
    obs = ObservationConfig()
    trained = x_metaworld_x_dp3(obs)
    trained.observation_settings = None
    trained.depth_cloud = {"calibration": {"cameras": {"corner2": {}}}}
    assert (
        eval_check.fit_differences(
            trained, XMetaWorldEnvConfig(task="reach-v3", obs=ObservationConfig(depth=True))
        )
        == []
    )
    assert eval_check.fit_differences(trained, XMetaWorldEnvConfig(task="reach-v3")) == [
        "observation.images.corner2_depth: the policy makes its point cloud from this depth camera; the env has none"
    ]


def test_the_wrapped_make_policy_refuses_before_it_builds_anything():
    calls = []
    wrapped = eval_check._checking(lambda cfg, ds_meta=None, env_cfg=None, rename_map=None: calls.append(cfg))
    with pytest.raises(eval_check.CheckpointEnvMismatch):
        wrapped(cfg=lerobot_metaworld_x_act(), env_cfg=XMetaWorldEnvConfig(task="push-v3"), rename_map={})
    assert calls == []  # the real make_policy never ran
    wrapped(cfg=lerobot_metaworld_x_act(), env_cfg=MetaworldEnv(task="metaworld-push-v3"), rename_map={})
    assert len(calls) == 1
    # lerobot-train passes a dataset's metadata, not an env: no check
    wrapped(cfg=lerobot_metaworld_x_act(), ds_meta=object())
    assert len(calls) == 2


def test_lerobots_own_policy_in_lerobots_own_env_is_left_to_lerobot_but_not_in_ours():
    act = checkpoint(ACTConfig(), {"observation.image": visual(480, 480), "observation.state": state(4)})
    assert not eval_check._applies(act, AlohaEnv())
    assert eval_check._applies(act, XMetaWorldEnvConfig(task="push-v3"))
    assert not eval_check._applies(checkpoint(XACTConfig(), {}, pretrained_path=None), AlohaEnv())


def test_the_check_is_installed_where_lerobot_eval_calls_make_policy():
    import lerobot.policies.factory as factory
    import lerobot.scripts.lerobot_eval as eval_script

    eval_check.install()  # lerobot_eval may have been imported after the package
    assert getattr(factory.make_policy, eval_check._WRAPPED, False)
    assert getattr(eval_script.make_policy, eval_check._WRAPPED, False)
    eval_check.check_eval_compatibility()
