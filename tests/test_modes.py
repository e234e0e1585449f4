"""``interaction.mode``: the paper's ablations as settings of every X- policy (issue 9, first part).

Pinned for x_dp3, x_act and x_rise: in training, which branch's Cond sees the past (the hybrid coin
included); at inference, which output depends on the history (a chunk with a full history against
the same chunk after reset, same weights and seeds); and, through the real lerobot-train, that every
mode trains and acts.
"""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest
import torch
from commands import LEROBOT_TRAIN_MODULE, run_in_one_process, tiny_train_args
from common import (
    env_obs,
    make_policy,
    make_rise,
    make_x_act,
    small_head,
    train_batch,
    x_act_env_obs,
    x_act_train_batch,
)
from lerobot.configs.policies import PreTrainedConfig
from tiny_dataset import make_tiny_dataset

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.core.modes import MODES
from lerobot_ximitator.features import OBJECT_POSE

# mode -> (actions depend on the history, poses depend on the history) at inference
DEPENDS = {
    "bidirectional": (True, True),
    "past_pose_to_action": (True, False),
    "past_action_to_pose": (False, True),
    "sep_aux": (False, False),
    "hybrid": (False, False),
    "uni_aux": (False, False),
    "mba_cascade": (False, False),
}
DIFFUSION_ONLY = {"uni_aux", "mba_cascade"}  # x_act (ACT's L1 head) refuses them


def build(policy_type: str, mode: str, **inter):
    # the paper's rule (x_rise's and x_dp3's default is 0.5) unless a test asks
    inter.setdefault("rest_past_prob", 0.0)
    if policy_type == "x_dp3":
        policy = make_policy(
            "x_dp3", interaction=InteractionConfig(mode=mode, pose_head=small_head(), **inter)
        )
        return policy, lambda b: {
            k: v[:, None].repeat(1, 2, *[1] * (v.dim() - 1)) for k, v in env_obs(b).items()
        }
    if policy_type == "x_act":
        cfg = InteractionConfig(fusion="concat", n_cond_steps=4, mode=mode, pose_head=small_head(), **inter)
        return make_x_act(interaction=cfg), x_act_env_obs
    policy = make_rise("x_rise", interaction=InteractionConfig(mode=mode, pose_head=small_head(), **inter))
    return policy, lambda b: {k: v[:, None] for k, v in env_obs(b).items() if k == "observation.point_cloud"}


def batch_for(policy):
    return x_act_train_batch(policy) if policy.name == "x_act" else train_batch(policy)


def test_the_mode_table_covers_every_mode():
    assert set(DEPENDS) == set(MODES)


def cases():
    return [
        (p, m)
        for p in ("x_dp3", "x_act", "x_rise")
        for m in sorted(MODES)
        if p != "x_act" or m not in DIFFUSION_ONLY
    ]


@pytest.mark.parametrize(("policy_type", "mode"), cases())
def test_training_gates_each_branch_by_the_mode(policy_type, mode):
    policy, _ = build(policy_type, mode)
    batch = batch_for(policy)
    batch["action_is_pad"][0, 0] = True  # row 0 has no past whatever the mode
    torch.manual_seed(0)
    seen = set()
    for _ in range(12):
        chunks = policy.split_training_batch(batch, mask_padding=True)
        assert chunks.has_past.tolist() == [False, True, True, True]
        a, p = chunks.action_has_past, chunks.pose_has_past
        assert not a[0] and not p[0]
        seen.add((bool(a[1:].all()), bool(p[1:].all())))
        assert a[1:].all() == a[1:].any() and p[1:].all() == p[1:].any()  # one decision per batch
    if mode == "hybrid":  # a coin per batch: conditioned batches and sep_aux batches
        assert seen == {(True, True), (False, False)}
    else:
        assert seen == {MODES[mode].reads}
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and "loss_pose" in info


@pytest.mark.parametrize("prob", [0.0, 1.0])
def test_hybrid_prob_zero_and_one_are_sep_aux_and_bidirectional_in_training(prob):
    policy, _ = build("x_dp3", "hybrid", hybrid_prob=prob)
    batch = train_batch(policy)
    for _ in range(5):
        chunks = policy.split_training_batch(batch, mask_padding=False)
        assert chunks.action_has_past.all() == chunks.pose_has_past.all() == (prob == 1.0)


@pytest.mark.parametrize("policy_type", ["x_dp3", "x_act", "x_rise"])
@pytest.mark.parametrize("mode", ["bidirectional", "sep_aux"])
def test_rest_past_gives_rows_near_the_episode_start_the_past_of_an_object_at_rest(policy_type, mode):
    policy, _ = build(policy_type, mode, rest_past_prob=1.0)
    batch = batch_for(policy)
    window, n = policy.config.window, policy.config.interaction.n_cond_steps
    pad = n - 3  # row 0 is 3 frames into its episode; the loader's padding is junk here
    for key in ("action", OBJECT_POSE):
        batch[f"{key}_is_pad"][0, :pad] = True
    batch[OBJECT_POSE][0, :pad] = 999.0
    true_past = window.split(batch[OBJECT_POSE])[0].clone()
    chunks = policy.split_training_batch(batch, mask_padding=True)
    assert chunks.has_past.tolist() == [False, True, True, True]
    reads_poses, reads_actions = MODES[mode].reads
    assert chunks.action_has_past.tolist() == [reads_poses] * 4  # row 0 too, where the mode reads poses
    assert chunks.pose_has_past.tolist() == [False] + [reads_actions] * 3  # the pose branch keeps its rule
    first = batch[OBJECT_POSE][0, pad]  # the episode's first pose
    assert torch.equal(chunks.past_poses[0, :pad], first.expand(pad, -1))
    assert torch.equal(chunks.past_poses[0, pad:], true_past[0, pad:])
    assert torch.equal(chunks.past_poses[1:], true_past[1:])
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)


def test_rest_past_prob_zero_draws_nothing_and_changes_nothing():
    policy, _ = build("x_rise", "bidirectional", rest_past_prob=0.0)
    batch = train_batch(policy)
    batch["action_is_pad"][0, 0] = True
    state = torch.get_rng_state()
    chunks = policy.split_training_batch(batch, mask_padding=True)
    assert torch.equal(torch.get_rng_state(), state)  # default training draws what it drew before
    assert chunks.action_has_past.tolist() == [False, True, True, True]
    with pytest.raises(ValueError, match="rest_past_prob must be in"):
        InteractionConfig(rest_past_prob=1.5).validate(16)


@pytest.mark.parametrize(
    ("policy_type", "args", "expected"),
    [
        ("x_rise", [], 0.5),
        ("x_rise", ["--interaction.mode=sep_aux"], 0.5),  # another interaction field keeps the default
        ("x_rise", ["--interaction.rest_past_prob=0"], 0.0),  # the paper's rule, asked for
        ("x_dp3", [], 0.5),
        ("x_dp3", ["--interaction.mode=sep_aux"], 0.5),
        ("x_dp3", ["--interaction.rest_past_prob=0"], 0.0),
        ("x_act", [], 0.0),
    ],
)
def test_rest_past_prob_defaults_per_policy_type_as_the_command_line_builds_it(policy_type, args, expected):
    # draccus rebuilds a nested config from its class defaults once one of its fields is given, which
    # is why the per-policy default is resolved in the config's __post_init__ (not a default_factory)
    config_class = PreTrainedConfig.get_choice_class(policy_type)
    config = draccus.parse(config_class, args=args)
    assert config.interaction.rest_past_prob == expected
    assert draccus.decode(config_class, draccus.encode(config)).interaction.rest_past_prob == expected


def _chunk(policy, obs, history: bool):
    """Actions and poses of one chunk, with a full history of fixed values or after reset()."""
    policy.eval().reset()
    inter = policy.interaction
    if history:
        g = torch.Generator().manual_seed(1)
        n, batch = inter.config.n_cond_steps, 2
        inter.history.append(torch.rand(batch, n, inter.action_dim, generator=g) * 2 - 1,
                             torch.rand(batch, n, inter.pose_dim, generator=g) * 2 - 1)  # fmt: skip
    torch.manual_seed(0)
    actions = policy.predict_action_chunk(obs)
    poses = inter.history.poses[:, -actions.shape[1] :].clone()  # the chunk just predicted
    return actions, poses


@pytest.mark.parametrize(("policy_type", "mode"), cases())
def test_at_inference_only_the_branches_the_mode_conditions_read_the_history(policy_type, mode):
    policy, obs_fn = build(policy_type, mode)
    obs = obs_fn(2)
    with_actions, with_poses = _chunk(policy, obs, history=True)
    without_actions, without_poses = _chunk(policy, obs, history=False)
    actions_depend, poses_depend = DEPENDS[mode]
    assert torch.equal(with_actions, without_actions) != actions_depend, "actions"
    assert torch.equal(with_poses, without_poses) != poses_depend, "poses"


def _flags_per_chunk(policy, obs_fn, chunks: int) -> list[tuple[bool, bool]]:
    """(action branch reads the past, pose branch reads it) of each chunk of one episode."""
    seen, generate, predict_poses = [], policy.generate_actions, policy.interaction.predict_poses

    def spy_generate(obs, past_actions, past_poses, has_past, noise=None):
        seen.append([bool(has_past.all()), None])
        assert has_past.all() == has_past.any()  # rows of one episode batch move together
        return generate(obs, past_actions, past_poses, has_past, noise=noise)

    def spy_poses(context, past_actions, has_past, generator=None):
        seen[-1][1] = bool(has_past.all())
        return predict_poses(context, past_actions, has_past, generator)

    policy.generate_actions, policy.interaction.predict_poses = spy_generate, spy_poses
    policy.eval().reset()
    for t in range(chunks * policy.config.n_action_steps):
        policy.select_action(obs_fn(2, seed=t))
    policy.interaction.settle()
    return [tuple(f) for f in seen]


@pytest.mark.parametrize("policy_type", ["x_dp3", "x_act", "x_rise"])
def test_action_past_from_step_holds_the_action_branch_back_until_that_frame(policy_type):
    env_obs_fn = x_act_env_obs if policy_type == "x_act" else env_obs
    policy, _ = build(policy_type, "bidirectional", async_pose_branch=False)
    n, k = policy.config.interaction.n_cond_steps, policy.config.n_action_steps
    first = -(-n // k)  # the first chunk whose history holds N executed steps
    usual = [(False, False)] * first + [(True, True)] * 3
    assert _flags_per_chunk(policy, env_obs_fn, first + 3) == usual
    # from the start of chunk first + 1: that chunk starts exactly there, so it reads the past
    policy.config.interaction.action_past_from_step = (first + 1) * k
    later = [(False, False)] * first + [(False, True)] + [(True, True)] * 2
    assert _flags_per_chunk(policy, env_obs_fn, first + 3) == later
    assert _flags_per_chunk(policy, env_obs_fn, first + 3) == later  # reset() restarts the count


@pytest.mark.parametrize("bad", [-1, 2.5, True, "16"])
def test_action_past_from_step_must_be_a_frame_index(bad):
    with pytest.raises(ValueError, match="action_past_from_step must be an integer >= 0 or None"):
        InteractionConfig(action_past_from_step=bad).validate(16)


def test_an_unknown_mode_is_a_config_error():
    with pytest.raises(ValueError, match="interaction.mode must be one of"):
        InteractionConfig(mode="nonsense").validate(16)


@pytest.mark.parametrize("mode", sorted(DIFFUSION_ONLY))
def test_x_act_refuses_the_modes_that_need_a_diffusion_action_head(mode):
    with pytest.raises(ValueError, match=f"x_act does not support interaction.mode='{mode}'"):
        build("x_act", mode)


@pytest.mark.parametrize("policy_type", ["x_dp3", "x_rise"])
def test_uni_aux_is_one_head_over_actions_and_poses(policy_type):
    policy, obs_fn = build(policy_type, "uni_aux")
    inter = policy.interaction
    assert inter.pose_head is None and inter.cond is None  # no second head, no phi
    assert policy.action_head.dim == inter.action_dim + inter.pose_dim
    loss, info = policy.forward(batch_for(policy))
    d_a, d_p = inter.action_dim, inter.pose_dim
    assert loss.item() == pytest.approx(
        (d_a * info["loss_action"] + d_p * info["loss_pose"]) / (d_a + d_p), rel=1e-5
    )
    policy.eval()
    torch.manual_seed(0)
    actions = policy.predict_action_chunk(obs_fn(2))
    torch.manual_seed(0)
    joint = policy.executed(policy.action_head.sample(policy.base_condition(policy.encode(obs_fn(2)))))
    assert torch.equal(actions, joint[..., :d_a])
    assert torch.equal(
        inter.history.poses[:, -actions.shape[1] :], joint[..., d_a:]
    )  # the poses of the same sample


@pytest.mark.parametrize("policy_type", ["x_dp3", "x_rise"])
def test_mba_cascade_conditions_the_actions_on_the_pose_heads_own_sample(policy_type):
    policy, obs_fn = build(policy_type, "mba_cascade")
    inter = policy.interaction
    fed = []
    real = inter.cascade.forward
    inter.cascade.forward = lambda base, poses: fed.append(poses.clone()) or real(base, poses)
    batch = batch_for(policy)
    policy.forward(batch)  # training: the sample, not the ground truth
    window = policy.config.window
    truth = window.split(batch["observation.object_pose"])[1]
    assert fed[0].shape == truth.shape and not torch.allclose(fed[0], truth)
    policy.eval()
    policy.predict_action_chunk(obs_fn(2))  # inference: the same step's poses are the ones recorded
    assert torch.equal(inter.history.poses, policy.executed(fed[1])[:, -inter.config.n_cond_steps :])


TRAINED_MODES = sorted(set(MODES) - {"bidirectional"})  # bidirectional: test_train_e2e.py


@pytest.fixture(scope="module")
def mode_checkpoints(tmp_path_factory) -> dict[str, Path]:
    """x_dp3 trained 3 steps in each mode of TRAINED_MODES through lerobot-train's own entry point, the modes
    one after another in one process (tests/one_process.py): ``{mode: pretrained_model folder}``."""
    tmp = tmp_path_factory.mktemp("modes")
    root = tmp / "ds"
    make_tiny_dataset(root, num_episodes=2, episode_length=20)
    outs = {mode: tmp / mode for mode in TRAINED_MODES}
    calls = [tiny_train_args(root, out, "x_dp3", steps=3)[1:]
             + [f"--policy.interaction.mode={mode}", "--policy.interaction.n_cond_steps=4"]
             for mode, out in outs.items()]  # fmt: skip
    assert len(run_in_one_process(LEROBOT_TRAIN_MODULE, calls)) == len(TRAINED_MODES)
    return {mode: out / "checkpoints" / "last" / "pretrained_model" for mode, out in outs.items()}


@pytest.mark.slow
@pytest.mark.parametrize("mode", TRAINED_MODES)
def test_every_mode_trains_with_lerobot_train_then_acts(mode, mode_checkpoints):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_ximitator.policies.x_dp3.modeling_x_dp3 import XDP3Policy

    ckpt = mode_checkpoints[mode]
    policy = XDP3Policy.from_pretrained(ckpt)
    assert policy.config.interaction.mode == mode
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    for _ in range(6):  # past the first chunk (K = 8 > N = 4): the second one has a history
        action = post(policy.select_action(pre(dict(env_obs(1)))))
        assert action.shape == (1, 4) and torch.isfinite(action).all()
    assert policy.current_pose.shape == (1, 9)
