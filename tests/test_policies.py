import pytest
import torch
from common import DA, env_obs, make_policy, train_batch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
def test_losses_are_finite_and_reported(kind):
    policy = make_policy(kind)
    loss, info = policy.forward(train_batch(policy))
    assert torch.isfinite(loss) and loss.ndim == 0
    assert "loss_action" in info
    if kind == "x_dp3":
        assert set(info) == {"loss_action", "loss_pose"}
        assert loss.item() == pytest.approx(info["loss_action"] + info["loss_pose"], rel=1e-5)
    per_sample, _ = policy.forward(train_batch(policy), reduction="none")
    assert per_sample.shape == (4,)


def test_padded_conditions_make_no_past_samples_in_training():
    policy = make_policy("x_dp3")
    # the paper's rule: x_dp3's default (0.5) gives random no-past rows a past at rest
    # (tests/test_modes.py pins that)
    policy.interaction.config.rest_past_prob = 0.0
    policy.interaction.augment = lambda a, p: (a, p)  # no noise: compare exactly
    seen = {}
    orig = policy.interaction.conditions

    def spy(f_vis, pa, pp, has_past, pose_has_past=None):
        seen["has_past"] = has_past.clone()
        seen["pose_has_past"] = pose_has_past.clone()
        return orig(f_vis, pa, pp, has_past, pose_has_past=pose_has_past)

    policy.interaction.conditions = spy
    batch = train_batch(policy)
    batch["action_is_pad"][1, 0] = True
    batch["observation.object_pose_is_pad"][2, 3] = True
    policy.forward(batch)
    assert seen["has_past"].tolist() == seen["pose_has_past"].tolist() == [True, False, False, True]


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
def test_tiny_overfit_loss_falls(kind):
    torch.manual_seed(0)
    policy = make_policy(kind)
    batch = train_batch(policy, batch_size=8)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)

    def eval_loss():
        torch.manual_seed(123)  # same noise / timesteps for the before and after measurement
        with torch.no_grad():
            return policy.forward(batch)[0].item()

    before = eval_loss()
    for _ in range(100):
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < 0.6 * before, (before, after)


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
@pytest.mark.parametrize("batch_size", [1, 3])
def test_select_action_shapes(kind, batch_size):
    policy = make_policy(kind).eval()
    for step in range(10):
        action = policy.select_action(env_obs(batch_size, seed=step))
        assert action.shape == (batch_size, DA)
        assert torch.isfinite(action).all()
    if kind == "x_dp3":
        assert policy.current_pose.shape == (batch_size, 9)
        assert policy.interaction.history.num_filled.tolist() == [8] * batch_size


def test_x_dp3_history_first_chunk_has_no_past_then_conditions_on_executed_steps():
    policy = make_policy("x_dp3").eval()
    seen = []
    orig = policy.generate_actions

    def spy(obs, past_actions, past_poses, has_past, noise=None):
        seen.append((past_actions.clone(), past_poses.clone(), has_past.clone()))
        return orig(obs, past_actions, past_poses, has_past, noise=noise)

    policy.generate_actions = spy
    actions = [policy.select_action(env_obs(2, seed=s)) for s in range(9)]
    assert len(seen) == 2 and not seen[0][2].any() and seen[1][2].all()
    # the condition of chunk 2 is exactly the (normalised) actions executed in chunk 1
    assert torch.allclose(seen[1][0], torch.stack(actions[:8], dim=1))
    policy.reset()
    policy.select_action(env_obs(2))
    assert not seen[2][2].any()


def test_batch_rows_do_not_interfere():
    policy = make_policy("x_dp3").eval()
    obs_a, obs_b, obs_c = env_obs(1, 1), env_obs(1, 2), env_obs(1, 3)
    cat = lambda x, y: {k: torch.cat([x[k], y[k]]) for k in x}  # noqa: E731

    def run(other):
        policy.reset()
        torch.manual_seed(0)
        return torch.stack([policy.select_action(cat(obs_a, other)) for _ in range(12)])

    first, second = run(obs_b), run(obs_c)
    assert torch.allclose(first[:, 0], second[:, 0], atol=1e-5)
    assert not torch.allclose(first[:, 1], second[:, 1])


def test_n_action_steps_different_from_n():
    policy = make_policy("x_dp3", n_action_steps=3).eval()
    for s in range(7):
        policy.select_action(env_obs(2, seed=s))
    assert policy.interaction.history.num_filled.tolist() == [8, 8]  # 3 chunks x 3 steps, capped at N
    policy = make_policy("x_dp3", n_action_steps=12, interaction=InteractionConfig(n_cond_steps=4)).eval()
    policy.select_action(env_obs(1))
    assert policy.interaction.history.num_filled.tolist() == [4]


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
def test_save_and_load_give_identical_actions(kind, tmp_path):
    policy = make_policy(kind)
    policy.forward(train_batch(policy))
    policy.eval()
    policy.save_pretrained(tmp_path)
    assert (tmp_path / "model.safetensors").exists()
    loaded = type(policy).from_pretrained(tmp_path)
    assert type(loaded.config) is type(policy.config)
    outs = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(7)
        outs.append(torch.stack([p.select_action(env_obs(2, seed=s)) for s in range(10)]))
    assert torch.equal(outs[0], outs[1])


def test_ema_is_saved_and_used_in_eval(tmp_path):
    policy = make_policy("dp3")
    opt = torch.optim.SGD(policy.parameters(), lr=0.5)
    for _ in range(3):
        loss, _ = policy.forward(train_batch(policy))
        opt.zero_grad()
        loss.backward()
        opt.step()
        policy.update()
    raw = {k: v.clone() for k, v in policy.state_dict().items()}
    policy.eval()
    ema = {k: v.clone() for k, v in policy.state_dict().items()}
    assert any(not torch.equal(raw[k], ema[k]) for k in raw)
    policy.train()
    assert all(torch.equal(raw[k], v) for k, v in policy.state_dict().items())
    policy.save_pretrained(tmp_path)
    assert all(
        torch.equal(raw[k], v) for k, v in policy.state_dict().items()
    )  # saving leaves training weights
    loaded = type(policy).from_pretrained(tmp_path)
    assert all(torch.equal(ema[k], v) for k, v in loaded.state_dict().items())


# --- bad input -------------------------------------------------------------------------------


def test_missing_object_pose_names_the_feature_and_the_fix():
    from common import features

    cfg = XDP3Config(
        input_features=features(None), output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))}
    )
    with pytest.raises(ValueError, match=r"observation\.object_pose.*lerobot-ximitator-record"):
        XDP3Policy(cfg)


def test_pose_length_not_multiple_of_nine():
    with pytest.raises(ValueError, match=r"9\*n"):
        make_policy("x_dp3", pose_dim=10)


@pytest.mark.parametrize("key", ["observation.object_pose", "observation.point_cloud"])
def test_nan_in_forward_is_a_clear_error(key):
    policy = make_policy("x_dp3")
    batch = train_batch(policy)
    batch[key][0, 1, 2] = float("nan")
    with pytest.raises(ValueError, match=key.replace(".", r"\.") + ".*NaN"):
        policy.forward(batch)


def test_nan_point_cloud_at_inference_is_a_clear_error():
    policy = make_policy("x_dp3").eval()
    obs = env_obs(2)
    obs["observation.point_cloud"][1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or inf"):
        policy.select_action(obs)


def test_env_point_cloud_shape_mismatch_is_a_clear_error():
    policy = make_policy("x_dp3").eval()
    obs = env_obs(1)
    obs["observation.point_cloud"] = torch.rand(1, 128, 3)
    with pytest.raises(ValueError, match=r"trained on \(64, 3\)"):
        policy.select_action(obs)


@pytest.mark.parametrize("bad", [0, 16, -1])
def test_n_action_steps_out_of_range_is_a_config_error(bad):
    with pytest.raises(ValueError, match="n_action_steps"):
        DP3Config(n_action_steps=bad)


@pytest.mark.parametrize("bad", [0, -3])
def test_n_cond_steps_out_of_range_is_a_config_error(bad):
    with pytest.raises(ValueError, match="n_cond_steps"):
        XDP3Config(interaction=InteractionConfig(n_cond_steps=bad))


def test_horizon_incompatible_with_unet_is_a_config_error():
    with pytest.raises(ValueError, match="divisible"):
        DP3Config(horizon=10, n_action_steps=4)


def test_masked_padding_leaves_padded_targets_out_of_the_loss():
    from common import small_head

    from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead

    head = DiffusionChunkHead(dim=3, chunk_length=8, cond_dim=4, config=small_head())
    head.unet.forward = lambda x, t, global_cond: torch.zeros_like(x)  # prediction 0: error = target**2
    target = torch.ones(2, 8, 3)
    target[:, -3:] = 1e3
    valid = torch.ones(2, 8, dtype=torch.bool)
    valid[:, -3:] = False
    assert torch.allclose(head.loss(target, torch.zeros(2, 4), valid), torch.ones(2))
    assert head.loss(target, torch.zeros(2, 4)).min() > 1e5  # unmasked, the padded steps dominate


def test_x_dp3_masked_loss_is_finite():
    policy = make_policy("x_dp3", do_mask_loss_for_padding=True)
    batch = train_batch(policy, batch_size=2)
    batch["action_is_pad"][:, -4:] = True
    batch["observation.object_pose_is_pad"][:, -4:] = True
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and set(info) == {"loss_action", "loss_pose"}


# --- the chunk API, data windows at episode ends, observation settings -------------------------------


def test_predict_action_chunk_records_each_chunk_once_and_select_action_does_not_double_record():
    policy = make_policy("x_dp3").eval()
    policy.predict_action_chunk(env_obs(2, seed=0))
    assert policy.interaction.history.num_filled.tolist() == [8, 8]
    first = policy.interaction.history.actions.clone()
    chunk = policy.predict_action_chunk(env_obs(2, seed=1))  # conditions on the first chunk's steps
    assert torch.equal(policy.interaction.history.actions, chunk)  # the window now holds exactly chunk 2
    assert not torch.equal(first, chunk)
    policy.reset()
    for s in range(8):  # one chunk through select_action: recorded once, not once per step
        policy.select_action(env_obs(2, seed=s))
    assert policy.interaction.history.num_filled.tolist() == [8, 8]


@pytest.mark.parametrize("kind", ["dp3", "x_dp3"])
def test_drop_n_last_frames_pads_at_most_k_minus_1_targets(kind, tmp_path):
    """Through LeRobot's own sampler (what lerobot-train builds from drop_n_last_frames)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.sampler import EpisodeAwareSampler
    from tiny_dataset import make_tiny_dataset

    cfg = make_policy(kind).config
    assert cfg.drop_n_last_frames == cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1 == 7
    tiny = make_tiny_dataset(tmp_path / "ds", num_episodes=2, episode_length=20)
    ds = LeRobotDataset(
        "local/tiny", root=tiny.root, delta_timestamps=resolve_delta_timestamps(cfg, tiny.meta)
    )
    eps = ds.meta.episodes
    sampler = EpisodeAwareSampler(
        eps["dataset_from_index"], eps["dataset_to_index"], drop_n_last_frames=cfg.drop_n_last_frames
    )
    target = slice(len(cfg.action_delta_indices) - cfg.horizon, None)  # the target part of the action window
    padded = [int(ds[i]["action_is_pad"][target].sum()) for i in sampler]
    assert max(padded) == cfg.n_action_steps - 1  # the last kept frame of each episode
    assert len(padded) == 2 * (20 - cfg.drop_n_last_frames)


SETTINGS = {"camera_name": "corner2", "num_points": 64, "crop_min": [-0.5, 0.2, 0.0], "state": "tcp_fingers"}


def test_observation_settings_mismatch_is_a_clear_error_and_can_be_overridden():
    from lerobot_ximitator.observation.settings import INFO_KEY

    policy = make_policy("x_dp3", observation_settings=dict(SETTINGS)).eval()
    same = {**env_obs(1), "info": {INFO_KEY: {**SETTINGS, "crop_min": (-0.5, 0.2, 0.0)}}}  # tuples == lists
    policy.select_action(same)
    other = {
        **env_obs(1),
        "info": {INFO_KEY: {**SETTINGS, "crop_min": [-0.5, 0.3, 0.0], "state": "hand_gripper"}},
    }
    policy.reset()
    with pytest.raises(
        ValueError,
        match=r"(?s)crop_min: trained with \[-0\.5, 0\.2, 0\.0\].*state:.*check_observation_settings=false",
    ):
        policy.select_action(other)
    policy = make_policy(
        "x_dp3", observation_settings=dict(SETTINGS), check_observation_settings=False
    ).eval()
    policy.select_action(other)  # knowingly evaluated elsewhere
    make_policy("x_dp3").eval().select_action(other)  # trained on data that does not say: nothing to check

    # a checkpoint from before a settings field existed: the field had the default preset's value
    from lerobot_ximitator.observation.config import ObservationConfig

    old = {
        k: v
        for k, v in ObservationConfig(num_points=64).to_dict().items()
        if k not in ("znear", "goal_points")
    }
    env_now = {**env_obs(1), "info": {INFO_KEY: ObservationConfig(num_points=64).to_dict()}}
    make_policy("x_dp3", observation_settings=old).eval().select_action(env_now)
    env_dp3 = {**env_obs(1), "info": {INFO_KEY: ObservationConfig(preset="dp3", num_points=64).to_dict()}}
    with pytest.raises(ValueError, match="znear: trained with 0.01, env has 0.1"):
        make_policy("x_dp3", observation_settings=old).eval().select_action(env_dp3)


def test_observation_settings_are_read_from_the_training_dataset(tmp_path):
    import json
    from types import SimpleNamespace

    from lerobot_ximitator.features import DATASET_SIDECAR

    (tmp_path / "meta").mkdir()
    (tmp_path / DATASET_SIDECAR).write_text(json.dumps({"obs": SETTINGS, "seed": 0}))
    policy = make_policy("dp3", dataset_meta=SimpleNamespace(root=tmp_path))
    # stored resolved: fields an older recorder did not write get the values it used (the default preset)
    from lerobot_ximitator.observation.config import ObservationConfig

    full = ObservationConfig(**SETTINGS).to_dict()
    assert policy.config.observation_settings == full and full["crop_max"] == [0.55, 1.05, 0.6]
    policy.save_pretrained(tmp_path / "ckpt")
    assert type(policy).from_pretrained(tmp_path / "ckpt").config.observation_settings == full
    (tmp_path / DATASET_SIDECAR).write_text("{not json")
    with pytest.raises(ValueError, match="not a valid observation-settings file"):
        make_policy("dp3", dataset_meta=SimpleNamespace(root=tmp_path))
