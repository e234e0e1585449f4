"""x_act: LeRobot's ACT plus the interaction. Equivalences with ACT, the target-only CVAE, errors."""

from __future__ import annotations

from dataclasses import asdict

import pytest
import torch
from common import CAMERAS, make_x_act, make_x_act_config, x_act_env_obs, x_act_train_batch
from lerobot.policies.act.modeling_act import ACT

from lerobot_ximitator.core.interaction import InteractionConfig


def _no_dropout(**overrides):
    return make_x_act(dropout=0.0, **overrides)


def _lerobot_act_with_the_same_weights(policy) -> ACT:
    """LeRobot's own ACT network carrying x_act's ACT weights (every parameter but the condition tokens')."""
    act = ACT(policy.config)
    missing, unexpected = act.load_state_dict(policy.model.state_dict(), strict=False)
    assert not missing and unexpected == ["cond_token_pos_embed.weight"]
    return act.train(policy.model.training)


def _act_batch(obs: dict, policy, target=None, target_pad=None) -> dict:
    batch = {"observation.state": obs["observation.state"], "observation.images": [obs[c] for c in CAMERAS]}
    if target is not None:
        batch["action"], batch["action_is_pad"] = target, target_pad
    return batch


def test_without_a_past_x_act_is_lerobot_act_at_inference():
    policy = _no_dropout().eval()
    obs = x_act_env_obs(3)
    ours, _ = policy.generate_actions(obs, *policy.interaction.past(obs["observation.state"]))
    theirs, _ = _lerobot_act_with_the_same_weights(policy)(_act_batch(obs, policy))
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-6)


def test_without_a_past_the_training_pass_is_lerobot_acts_on_the_target_slice():
    """Same weights, same seed: the CVAE and the decoder see exactly what ACT sees for the target chunk."""
    policy = _no_dropout().train()
    batch = x_act_train_batch(policy, batch_size=3)
    batch["action_is_pad"][:, 0] = True  # frame t-N is before the episode start: no past for any row
    batch["action_is_pad"][1, -3:] = True  # and one row runs past the episode end
    chunks = policy.split_training_batch(batch, mask_padding=True)
    assert not chunks.has_past.any()
    vis = policy.model.visual_tokens([batch[c] for c in CAMERAS])
    torch.manual_seed(7)
    ours, (mu, log_sigma_x2) = policy.model.predict_actions(
        batch["observation.state"],
        None,
        vis,
        None,
        chunks.has_past,
        chunks.target_actions,
        ~chunks.valid_actions,
    )
    act = _lerobot_act_with_the_same_weights(policy)
    torch.manual_seed(7)
    theirs, (mu_act, log_sigma_x2_act) = act(
        _act_batch(batch, policy, chunks.target_actions, ~chunks.valid_actions)
    )
    torch.testing.assert_close(mu, mu_act, rtol=0, atol=1e-6)
    torch.testing.assert_close(log_sigma_x2, log_sigma_x2_act, rtol=0, atol=1e-6)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-6)


def test_no_past_rows_of_a_mixed_batch_are_unaffected_by_the_condition_tokens():
    policy = _no_dropout().eval()
    obs = x_act_env_obs(4)
    n, pose_dim = policy.config.interaction.n_cond_steps, policy.config.pose_dim
    has_past = torch.tensor([True, False, True, False])
    past_actions, past_poses = torch.randn(4, n, 4), torch.randn(4, n, pose_dim)
    mixed, _ = policy.generate_actions(obs, past_actions, past_poses, has_past)
    none, _ = policy.generate_actions(obs, past_actions, past_poses, torch.zeros(4, dtype=torch.bool))
    allp, _ = policy.generate_actions(obs, past_actions, past_poses, torch.ones(4, dtype=torch.bool))
    torch.testing.assert_close(mixed[~has_past], none[~has_past], rtol=0, atol=1e-6)
    torch.testing.assert_close(mixed[has_past], allp[has_past], rtol=0, atol=1e-6)
    assert (mixed[has_past] - none[has_past]).abs().max() > 1e-4  # the tokens do act where there is a past
    # other past poses change the rows with a past only
    other, _ = policy.generate_actions(obs, past_actions, past_poses + 1, has_past)
    torch.testing.assert_close(other[~has_past], mixed[~has_past], rtol=0, atol=1e-6)
    assert (other[has_past] - mixed[has_past]).abs().max() > 1e-4


def test_the_cvae_and_the_l1_loss_see_only_the_target_slice():
    policy = _no_dropout().train()
    batch = x_act_train_batch(policy)
    n = policy.config.interaction.n_cond_steps
    policy.interaction.config.action_noise_std = 0.0  # noise draws would shift the RNG between the two runs
    torch.manual_seed(0)
    _, info = policy.forward(batch)
    changed = dict(batch)
    changed["action"] = batch["action"].clone()
    changed["action"][:, :n] += 5.0  # the conditional frames: only the pose branch may read them
    torch.manual_seed(0)
    _, info_changed = policy.forward(changed)
    assert info_changed["l1_loss"] == pytest.approx(info["l1_loss"], abs=1e-6)
    assert info_changed["kld_loss"] == pytest.approx(info["kld_loss"], abs=1e-6)
    assert info_changed["loss_pose"] != pytest.approx(info["loss_pose"], abs=1e-6)
    changed["action"][:, -1] += 5.0  # a target frame: the L1 loss must see it
    torch.manual_seed(0)
    _, info_target = policy.forward(changed)
    assert info_target["l1_loss"] > info["l1_loss"] + 0.1
    assert set(info) == {"l1_loss", "kld_loss", "loss_pose"}


def test_loss_falls_when_overfitting_one_batch():
    torch.manual_seed(0)
    policy = make_x_act().train()
    policy.model.backbone.requires_grad_(False)  # the ResNet's backward is most of the time; the rest learns
    batch = x_act_train_batch(policy, batch_size=2)
    opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for _ in range(20):
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-5:]) / 5 < 0.5 * sum(losses[:5]) / 5


def test_reset_clears_the_history_of_every_row():
    policy = make_x_act(n_action_steps=4).eval()
    obs = x_act_env_obs(2)
    for _ in range(8):
        policy.select_action(obs)
    assert policy.interaction.history.num_filled.tolist() == [4, 4]
    policy.reset()
    assert policy.interaction.history.actions is None and policy.current_pose is None
    assert len(policy._action_queue) == 0
    _, _, has_past = policy.interaction.past(obs["observation.state"])
    assert not has_past.any()


def test_save_and_load_give_identical_actions(tmp_path):
    policy = make_x_act().eval()
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path).eval()
    assert asdict(loaded.config.interaction) == asdict(policy.config.interaction)
    for p in (policy, loaded):
        p.reset()
    for t in range(10):
        obs = x_act_env_obs(2, seed=t)
        torch.manual_seed(t)
        a = policy.select_action(obs)
        torch.manual_seed(t)
        b = loaded.select_action(obs)
        assert torch.equal(a, b)
        assert torch.equal(policy.current_pose, loaded.current_pose)


def test_missing_object_pose_is_a_clear_error():
    with pytest.raises(ValueError, match="observation.object_pose"):
        make_x_act(pose_dim=None)


def test_temporal_ensembling_is_refused():
    with pytest.raises(ValueError, match="temporal_ensemble_coeff"):
        make_x_act_config(temporal_ensemble_coeff=0.01, n_action_steps=1)


@pytest.mark.parametrize("k", [0, 17])
def test_n_action_steps_out_of_range(k):
    with pytest.raises(ValueError, match=r"n_action_steps \(K\)"):
        make_x_act_config(n_action_steps=k)


def test_n_cond_steps_out_of_range():
    with pytest.raises(ValueError, match="n_cond_steps"):
        make_x_act_config(interaction=InteractionConfig(fusion="concat", n_cond_steps=0))


def test_a_fusion_ACT_cannot_take_is_refused():  # noqa: N802
    with pytest.raises(ValueError, match="x_act supports interaction.fusion"):
        make_x_act_config(interaction=InteractionConfig(fusion="add"))


def test_a_camera_missing_at_evaluation_is_a_clear_error():
    policy = make_x_act().eval()
    obs = x_act_env_obs(2)
    del obs[CAMERAS[1]]
    with pytest.raises(KeyError, match="observation.images.wrist.*cameras"):
        policy.select_action(obs)


def test_an_image_size_other_than_trainings_is_a_clear_error():
    policy = make_x_act().eval()
    obs = x_act_env_obs(2)
    obs[CAMERAS[0]] = torch.rand(2, 3, 96, 96)
    with pytest.raises(ValueError, match="image_height"):
        policy.select_action(obs)


def test_nan_image_is_a_clear_error():
    policy = make_x_act().train()
    batch = x_act_train_batch(policy)
    batch[CAMERAS[0]][0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.forward(batch)


def test_cpu_preset_fills_only_the_sizes_left_at_their_defaults():
    from lerobot_ximitator.policies.x_act.configuration_x_act import CPU_PRESET, XACTConfig

    cfg = XACTConfig(preset="cpu", dim_feedforward=2048)
    assert cfg.dim_model == CPU_PRESET["dim_model"] and cfg.n_encoder_layers == CPU_PRESET["n_encoder_layers"]
    assert cfg.dim_feedforward == 2048  # given explicitly: kept
    assert (cfg.chunk_size, cfg.n_action_steps, cfg.interaction.n_cond_steps) == (48, 8, 8)  # the paper's


@pytest.mark.parametrize(
    ("policy_type", "args", "fusion"),
    [
        ("x_act", ["--interaction.n_cond_steps=4"], "concat"),
        ("x_act", ["--interaction.pose_head.down_dims=[64,128]"], "concat"),
        ("x_dp3", ["--interaction.pose_head.num_inference_steps=2"], "add"),
    ],
)
def test_a_nested_option_on_the_command_line_keeps_the_other_defaults(policy_type, args, fusion):
    """draccus builds a nested config from its class's defaults once one of its fields is given."""
    import draccus
    from lerobot.configs.policies import PreTrainedConfig

    from lerobot_ximitator.core.diffusion_head import PoseHeadConfig

    cfg = draccus.parse(PreTrainedConfig.get_choice_class(policy_type), args=args)
    assert cfg.interaction.fusion == fusion
    light = PoseHeadConfig()
    assert cfg.interaction.pose_head.down_dims == light.down_dims == (64, 128)
    assert cfg.interaction.pose_head.diffusion_step_embed_dim == light.diffusion_step_embed_dim
    assert cfg.interaction.pose_head.timestep_spacing == light.timestep_spacing == "trailing"
    if "num_inference_steps" not in args[0]:  # the one-step default survives a sibling option
        assert cfg.interaction.pose_head.num_inference_steps == light.num_inference_steps == 1


def test_the_pose_target_is_min_max_normalised_under_acts_mean_std_mapping():
    """ACT normalises by mean/std; the pose head samples in [-1, 1] and decodes rotation columns, so the
    pose stays MIN_MAX (translation scaled, rotation untouched) for x_act too."""
    from lerobot_ximitator.policies.x_act.processor_x_act import make_x_act_pre_post_processors
    from lerobot_ximitator.processing import unnormalize_pose

    cfg = make_x_act_config()

    def stat(shape, lo, hi):
        return {"min": torch.full(shape, lo), "max": torch.full(shape, hi), "mean": torch.full(shape, 7.0),
                "std": torch.full(shape, 3.0)}  # fmt: skip

    stats = {cam: stat((3, 1, 1), 0.0, 1.0) for cam in CAMERAS}
    stats["observation.state"] = stat((4,), -1.0, 1.0)
    stats["action"] = stat((4,), -1.0, 1.0)
    stats["observation.object_pose"] = stat((9,), -0.5, 0.5)
    pre, _ = make_x_act_pre_post_processors(cfg, stats)
    pose = torch.tensor([[0.5, -0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]])
    batch = {**x_act_env_obs(1), "observation.object_pose": pose, "action": torch.zeros(1, 4)}
    out = pre(batch)
    torch.testing.assert_close(
        out["observation.object_pose"], torch.tensor([[1.0, -1.0, 0, 1, 0, 0, 0, 1, 0]])
    )
    torch.testing.assert_close(out["observation.state"], (batch["observation.state"] - 7.0) / (3.0 + 1e-8))
    torch.testing.assert_close(unnormalize_pose(pre, out["observation.object_pose"]), pose)


def test_the_pose_condition_of_a_row_without_a_past_is_pooled_f_vis_alone():
    policy = _no_dropout().eval()
    obs = x_act_env_obs(2)
    vis = policy.model.visual_tokens([obs[c] for c in CAMERAS])
    n = policy.config.interaction.n_cond_steps
    has_past = torch.tensor([False, True])
    with torch.no_grad():
        a = policy.interaction.pose_condition(vis, torch.randn(2, n, 4), has_past)
        b = policy.interaction.pose_condition(vis, torch.randn(2, n, 4), has_past)
    torch.testing.assert_close(a[0], vis.pooled()[0], rtol=0, atol=0)
    torch.testing.assert_close(b[0], a[0], rtol=0, atol=0)
    assert (a[1] - b[1]).abs().max() > 1e-4  # F_act does enter where there is a past


def test_eval_after_a_train_call_on_the_policy_or_its_network_restores_eval_mode():
    """x_act's eval() skips the module walk when already in eval mode; it must still undo train()."""
    policy = make_x_act().eval()
    policy.model.train()
    policy.eval()
    assert not any(m.training for m in policy.modules())
    policy.train()
    policy.select_action(x_act_env_obs(1))  # ACT's select_action calls eval()
    assert not any(m.training for m in policy.modules())
