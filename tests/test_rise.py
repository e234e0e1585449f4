"""rise and x_rise: sizes and presets, the readout conditioning, save/load, and the clear errors."""

from __future__ import annotations

import logging

import pytest
import torch
from common import DA, P, env_obs, features, make_rise, small_head, train_batch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig
from lerobot_ximitator.policies.rise.modeling_rise import RISEPolicy
from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig
from lerobot_ximitator.policies.x_rise.modeling_x_rise import XRISEPolicy

OUT = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(DA,))}


def rise_batch(policy, batch_size: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    """train_batch's windows, with one point-cloud frame of points in [0, 1]^3 metres."""
    b = train_batch(policy, batch_size, seed)
    b["observation.point_cloud"] = (b["observation.point_cloud"] + 1) / 2
    return b


def n_params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_sizes_give_the_papers_parameter_counts():
    """RISE ~51 M (encoder 14.6 M + transformer 16.8 M + UNet 19.5 M); the authors' X-RISE 71 M."""
    rise = RISEPolicy(RISEConfig(input_features=features(None), output_features=OUT, device="cpu"))
    assert n_params(rise.encoder) == pytest.approx(14.6e6, rel=0.01)
    assert n_params(rise.transformer) == pytest.approx(16.8e6, rel=0.01)
    assert n_params(rise.action_head) == pytest.approx(19.5e6, rel=0.02)
    light = XRISEPolicy(XRISEConfig(input_features=features(9), output_features=OUT, device="cpu"))
    paper = XRISEPolicy(
        XRISEConfig(
            input_features=features(9), output_features=OUT, device="cpu", pose_head_like_action_head=True
        )
    )
    assert n_params(light) / n_params(rise) < 1.25
    assert n_params(paper.interaction.pose_head) == pytest.approx(n_params(rise.action_head), rel=0.01)
    # phi: Linear(N*D -> 256) - ReLU - Linear(256 -> 512), as the authors' X-RISE
    phi_a = paper.interaction.cond.phi_a.net
    assert [type(m).__name__ for m in phi_a] == ["Linear", "ReLU", "Linear"]
    assert (phi_a[0].in_features, phi_a[0].out_features, phi_a[2].out_features) == (8 * 9, 256, 512)


def test_cpu_preset_fills_only_the_fields_left_at_their_defaults():
    cfg = RISEConfig(preset="cpu", dim_model=384, n_heads=8)
    assert cfg.dim_model == 384  # given: kept
    assert cfg.dim_feedforward == 1024 and cfg.n_encoder_layers == 2
    assert tuple(cfg.encoder_widths) == (32, 64, 128, 256)
    assert tuple(cfg.action_head.down_dims) == (128, 256)
    assert cfg.action_head.prediction_type == "epsilon" and cfg.action_head.num_inference_steps == 20
    again = RISEConfig(
        **{f: getattr(cfg, f) for f in ("preset", "dim_model", "encoder_widths", "action_head")}
    )
    assert again.dim_model == 384 and tuple(again.action_head.down_dims) == (128, 256)  # reloads as saved


def test_pose_head_like_action_head_copies_the_action_heads_settings():
    cfg = XRISEConfig(preset="cpu", pose_head_like_action_head=True)
    assert cfg.interaction.pose_head.down_dims == cfg.action_head.down_dims == (128, 256)
    assert cfg.interaction.pose_head.prediction_type == "epsilon"
    assert cfg.interaction.pose_head.num_inference_steps == 20
    assert XRISEConfig().interaction.pose_head.down_dims == (64, 128)  # the lightweight default
    assert XRISEConfig().interaction.fusion == "readout"


@pytest.mark.parametrize("kind", ["rise", "x_rise"])
def test_losses_and_gradients_reach_every_trained_part(kind):
    policy = make_rise(kind)
    batch = rise_batch(policy)
    if kind == "x_rise":  # two samples start within N frames of their episode: no past, the base readout
        batch["action_is_pad"][:2, 0] = batch["observation.object_pose_is_pad"][:2, 0] = True
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss)
    assert set(info) == ({"loss_action"} if kind == "rise" else {"loss_action", "loss_pose"})
    loss.backward()
    parts = ["encoder", "transformer", "readout_embed", "action_head"]
    if kind == "x_rise":
        parts += ["interaction.cond.phi_a", "interaction.cond.phi_p", "interaction.pose_head"]
    for part in parts:
        grads = [p.grad for p in policy.get_submodule(part).parameters()]
        assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads), part


def test_no_past_rows_get_exactly_the_rise_readout_and_rows_with_a_past_do_not():
    """X-RISE's action branch on a mixed batch: the no-past row is RISE (same weights, same noise)."""
    torch.manual_seed(0)
    x_rise = make_rise("x_rise").eval()
    rise = make_rise("rise").eval()
    missing, unexpected = rise.load_state_dict(x_rise.state_dict(), strict=False)
    assert not missing and all(k.startswith("interaction.") for k in unexpected)
    obs = {"observation.point_cloud": env_obs(2)["observation.point_cloud"][:, None]}
    noise = torch.randn(2, x_rise.config.horizon, DA)
    has_past = torch.tensor([True, False])
    past_actions, past_poses = torch.rand(2, 8, DA) * 2 - 1, torch.rand(2, 8, 9) * 2 - 1
    with torch.no_grad():
        got, readouts = x_rise.generate_actions(obs, past_actions, past_poses, has_past, noise=noise)
        want = rise.generate_chunk(obs, noise=noise)
        pose_cond = x_rise.interaction.pose_condition(readouts, past_actions, has_past)
    assert torch.equal(got[1], want[1])
    assert not torch.allclose(got[0], want[0])
    assert torch.equal(pose_cond[1], readouts.base[1]) and not torch.allclose(pose_cond[0], readouts.base[0])


@pytest.mark.parametrize("kind", ["rise", "x_rise"])
def test_save_and_load_give_identical_actions(kind, tmp_path):
    policy = make_rise(kind)
    policy.forward(rise_batch(policy))  # a training pass moves the BatchNorm running stats
    policy.eval()
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path)
    outs = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(7)
        outs.append(torch.stack([p.select_action(env_obs(2, seed=s)) for s in range(12)]))
    assert torch.equal(outs[0], outs[1])


def test_rise_ignores_the_robot_state_and_never_normalises_the_cloud():
    """Voxels are 5 mm in metres: the pre-processor must leave the cloud as it is."""
    from lerobot_ximitator.policies.rise.processor_rise import make_rise_pre_post_processors

    policy = make_rise("rise").eval()
    stats = {
        "observation.point_cloud": {"min": torch.full((3,), -2.0), "max": torch.full((3,), 3.0)},
        "observation.state": {"min": torch.zeros(4), "max": torch.ones(4) * 9},
        "action": {"min": -torch.ones(DA) * 2, "max": torch.ones(DA) * 2},
    }
    pre, _ = make_rise_pre_post_processors(policy.config, stats)
    obs = env_obs(2)
    out = pre(dict(obs))
    assert torch.equal(out["observation.point_cloud"], obs["observation.point_cloud"])
    a = []
    for state in (obs["observation.state"], obs["observation.state"] * 0 + 5):
        policy.reset()
        torch.manual_seed(3)
        a.append(policy.select_action({**obs, "observation.state": state}))
    assert torch.equal(a[0], a[1])


def test_missing_object_pose_names_the_feature_and_the_fix():
    cfg = XRISEConfig(input_features=features(None), output_features=OUT)
    with pytest.raises(ValueError, match="observation.object_pose.*lerobot-ximitator-record"):
        XRISEPolicy(cfg)


@pytest.mark.parametrize("where", ["train", "eval"])
def test_an_all_cropped_point_cloud_is_a_clear_error(where):
    """The env pads a cloud whose crop kept no point with zeros: that is no observation."""
    policy = make_rise("x_rise")
    if where == "train":
        batch = rise_batch(policy)
        batch["observation.point_cloud"][2] = 0.0
        with pytest.raises(ValueError, match=r"rows \[2\] are empty.*crop"):
            policy.forward(batch)
    else:
        obs = env_obs(2)
        obs["observation.point_cloud"][1] = 0.0
        with pytest.raises(ValueError, match=r"rows \[1\] are empty"):
            policy.eval().select_action(obs)


def test_nan_point_cloud_is_a_clear_error():
    policy = make_rise("rise").eval()
    obs = env_obs(1)
    obs["observation.point_cloud"][0, 3, 1] = float("nan")
    with pytest.raises(ValueError, match="observation.point_cloud.*NaN"):
        policy.select_action(obs)


def test_env_point_cloud_shape_mismatch_is_a_clear_error():
    policy = make_rise("rise").eval()
    obs = env_obs(1)
    obs["observation.point_cloud"] = torch.rand(1, P * 2, 3)
    with pytest.raises(ValueError, match=r"trained on \(64, 3\)"):
        policy.select_action(obs)


def test_a_cloud_over_the_token_budget_is_truncated_deterministically_and_logged(caplog):
    policy = make_rise("rise", max_tokens=5).eval()
    obs = env_obs(2)
    with caplog.at_level(logging.WARNING):
        out = policy.encoder.encode(obs["observation.point_cloud"])
    assert out.num_tokens.tolist() == [5, 5] and (out.num_dropped > 0).all()
    assert "more than max_tokens=5" in caplog.text
    again = policy.encoder.encode(obs["observation.point_cloud"])
    assert torch.equal(out.tokens, again.tokens) and torch.equal(out.pos, again.pos)
    policy.select_action(obs)  # and the policy acts on the kept tokens


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("n_obs_steps", 2, "n_obs_steps must be 1"),
        ("token_truncation", "random", "token_truncation"),
        ("voxel_size", 0.0, "voxel_size"),
        ("n_heads", 5, "divisible by n_heads"),
        ("preset", "gpu", "preset must be one of"),
    ],
)
def test_bad_settings_are_config_errors(field, value, match):
    with pytest.raises(ValueError, match=match):
        RISEConfig(**{field: value})


def test_a_fusion_rise_cannot_take_is_refused():
    with pytest.raises(ValueError, match="x_rise supports interaction.fusion in \\['readout'\\]"):
        XRISEConfig(interaction=InteractionConfig(fusion="add", pose_head=small_head()))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("kind", ["rise", "x_rise"])
def test_cuda_training_step_and_actions_agree_with_the_cpu(kind):
    """The same weights on CUDA: the loss of a fixed batch and the first chunk (same noise) as on the CPU."""
    policy = make_rise(kind).eval()
    obs = {"observation.point_cloud": env_obs(2)["observation.point_cloud"][:, None]}
    noise = torch.randn(2, policy.config.horizon, DA)
    past = (torch.zeros(2, 8, DA), torch.zeros(2, 8, 9), torch.zeros(2, dtype=torch.bool))
    with torch.no_grad():
        want = (
            policy.generate_actions(obs, *past, noise=noise)[0]
            if kind == "x_rise"
            else policy.generate_chunk(obs, noise=noise)
        )
    gpu = policy.to("cuda")
    gpu.config.device = "cuda"
    cuda = {k: v.cuda() for k, v in obs.items()}
    with torch.no_grad():
        if kind == "x_rise":
            got = gpu.generate_actions(cuda, *(p.cuda() for p in past), noise=noise.cuda())[0]
        else:
            got = gpu.generate_chunk(cuda, noise=noise.cuda())
    assert torch.allclose(got.cpu(), want, atol=1e-4)
    gpu.train()
    batch = {k: v.cuda() for k, v in rise_batch(gpu).items()}
    loss, _ = gpu.forward(batch)
    loss.backward()
    assert torch.isfinite(loss)
    gpu.eval().reset()
    action = gpu.select_action({k: v.cuda() for k, v in env_obs(2).items()})
    assert action.is_cuda and action.shape == (2, DA)


def test_without_a_past_x_rises_training_pass_is_rises():
    """Same weights, same seeds, train mode (dropout on): with no past for any row, x_rise's action
    condition is RISE's readout and its action loss is RISE's on the same target chunk."""
    torch.manual_seed(0)
    paper_rule = InteractionConfig(pose_head=small_head(), rest_past_prob=0.0)  # no past before N frames
    x_rise, rise = make_rise("x_rise", interaction=paper_rule).train(), make_rise("rise").train()
    missing, _ = rise.load_state_dict(x_rise.state_dict(), strict=False)
    assert not missing
    batch = rise_batch(x_rise)
    batch["action_is_pad"][:, 0] = batch["observation.object_pose_is_pad"][:, 0] = (
        True  # t-N before the start
    )
    chunks = x_rise.split_training_batch(batch, x_rise.config.do_mask_loss_for_padding)
    assert not chunks.action_has_past.any()
    torch.manual_seed(1)
    f_vis = x_rise.encode(batch)
    cond, _ = x_rise.interaction.training_conditions(f_vis, chunks.past_actions, chunks.past_poses,
                                                     chunks.action_has_past, pose_has_past=chunks.pose_has_past)  # fmt: skip
    torch.manual_seed(2)
    ours = x_rise.action_head.loss(chunks.target_actions, cond, chunks.valid_actions)
    torch.manual_seed(1)
    base = rise.base_condition(rise.encode(batch))
    torch.manual_seed(2)
    theirs = rise.action_head.loss(chunks.target_actions, base, chunks.valid_actions)
    assert torch.equal(cond, base) and torch.equal(ours, theirs)
    # and a past changes the condition (the test could fail)
    with_past = x_rise.interaction.training_conditions(f_vis, chunks.past_actions, chunks.past_poses,
                                                       torch.ones_like(chunks.action_has_past),
                                                       pose_has_past=chunks.pose_has_past)[0]  # fmt: skip
    assert not torch.allclose(with_past, base)
