"""The pose branch off the action's critical path (``interaction.async_pose_branch``, core/background.py).

Pinned for every X- policy: the same actions, poses and histories with the switch on and off; the
action returned while the pose branch is still running; reset() in the middle of a pending pose
computation; a failing pose head surfacing at the next call with a clear message; copies of a policy
with a chunk in flight.
"""

from __future__ import annotations

import copy
import math
import threading

import pytest
import torch
from common import env_obs, make_policy, make_rise, make_x_act, small_head, x_act_env_obs

from lerobot_ximitator.core.interaction import InteractionConfig

# the pose branch runs on one intra-op thread inline and on its worker: test it from a caller with two
pytestmark = pytest.mark.usefixtures("two_torch_threads")


def _x_dp3(async_pose_branch: bool = True):
    inter = InteractionConfig(pose_head=small_head(), async_pose_branch=async_pose_branch)
    return make_policy("x_dp3", interaction=inter).eval(), env_obs


def _x_act(async_pose_branch: bool = True):
    inter = InteractionConfig(fusion="concat", pose_head=small_head(), async_pose_branch=async_pose_branch)
    return make_x_act(interaction=inter).eval(), x_act_env_obs


def _x_rise(async_pose_branch: bool = True):
    inter = InteractionConfig(pose_head=small_head(), async_pose_branch=async_pose_branch)
    return make_rise("x_rise", interaction=inter).eval(), env_obs


X_POLICIES = {"x_dp3": _x_dp3, "x_act": _x_act, "x_rise": _x_rise}


def _episode(policy, obs_fn, steps: int, seed: int = 0):
    """Actions, current poses and the history after every step, for a fixed seed."""
    policy.reset()
    torch.manual_seed(seed)
    actions, poses, histories = [], [], []
    for t in range(steps):
        actions.append(policy.select_action(obs_fn(2, seed=t)))
        poses.append(policy.current_pose.clone())
        h = policy.interaction.history
        histories.append((h.actions.clone(), h.poses.clone(), h.num_filled.clone()))
    return actions, poses, histories


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_switch_on_and_off_give_bit_identical_actions_poses_and_histories(policy_type):
    background, obs_fn = X_POLICIES[policy_type](async_pose_branch=True)
    inline, _ = X_POLICIES[policy_type](async_pose_branch=False)
    inline.load_state_dict(background.state_dict())
    steps = 3 * background.config.n_action_steps  # three chunks at batch 2
    got, want = _episode(background, obs_fn, steps), _episode(inline, obs_fn, steps)
    for t in range(steps):
        assert torch.equal(got[0][t], want[0][t]), f"action at step {t}"
        assert torch.equal(got[1][t], want[1][t]), f"current_pose at step {t}"
        for a, b in zip(got[2][t], want[2][t], strict=True):
            assert torch.equal(a, b), f"history at step {t}"
    assert want[2][-1][2].tolist() == [8, 8]  # the histories were really filled


def _gated_pose_branch(policy):
    """Make the pose branch wait for ``release``; ``finished`` is set when it has returned."""
    release, finished = threading.Event(), threading.Event()
    real = policy.interaction.predict_poses

    def gated(context, past_actions, has_past, generator=None):
        release.wait(timeout=30)
        out = real(context, past_actions, has_past, generator)
        finished.set()
        return out

    policy.interaction.predict_poses = gated
    return release, finished


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_the_action_is_returned_before_the_pose_branch_finishes(policy_type):
    policy, obs_fn = X_POLICIES[policy_type]()
    release, finished = _gated_pose_branch(policy)
    action = policy.select_action(obs_fn(2))  # inline, this would block until release times out
    assert action.shape[0] == 2 and not finished.is_set()
    release.set()
    assert policy.current_pose.shape == (2, 9)  # waits for the pose branch
    assert finished.is_set()


def _first_chunk_without_past(policy, obs_fn, step: int):
    """The action at ``step`` (a chunk start) with the history dropped just before it."""
    policy.reset()
    torch.manual_seed(0)
    for t in range(step):
        policy.select_action(obs_fn(2, seed=t))
    policy.interaction.reset_inference()
    return policy.select_action(obs_fn(2, seed=step))


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_a_pose_job_still_running_at_the_chunk_boundary_gives_the_inline_results(policy_type):
    """The pose job of the chunk that completes the first N-frame past is held until the call that
    starts the next chunk has begun (nothing reads the history in between, which would wait for it):
    that call must wait for it, and every action, the poses and the history come out bit-identical to
    the inline run's."""
    background, obs_fn = X_POLICIES[policy_type](async_pose_branch=True)
    inline, _ = X_POLICIES[policy_type](async_pose_branch=False)
    with torch.no_grad():  # away from the initialisation, where the past poses' projection starts at zero
        generator = torch.Generator().manual_seed(0)
        for p in background.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=generator))
    inline.load_state_dict(background.state_dict())
    k, n = background.config.n_action_steps, background.config.interaction.n_cond_steps
    boundary = k * math.ceil(n / k)  # the first chunk whose condition has a past (N executed frames)
    steps = boundary + k + 1
    inline.reset()
    torch.manual_seed(0)
    want = [inline.select_action(obs_fn(2, seed=t)) for t in range(steps)]
    background.reset()
    torch.manual_seed(0)
    got = []
    for t in range(steps):
        if t == boundary - k:  # hold the pose job of the chunk that starts now
            if t > 0:  # wait for the job before it, so that only this one is held
                assert background.current_pose is not None
            release, finished = _gated_pose_branch(background)
        if t == boundary:  # its poses are still held back
            assert not finished.is_set()
            threading.Timer(0.3, release.set).start()  # freed only once this call is under way
        got.append(background.select_action(obs_fn(2, seed=t)))
    assert finished.is_set()
    for t in range(steps):
        assert torch.equal(got[t], want[t]), f"action at step {t}"
    assert torch.equal(background.current_pose, inline.current_pose)
    for name in ("actions", "poses", "num_filled"):
        assert torch.equal(
            getattr(background.interaction.history, name), getattr(inline.interaction.history, name)
        )
    # the control: at the boundary the past matters (a call that did not wait would act differently)
    assert not torch.equal(want[boundary], _first_chunk_without_past(inline, obs_fn, boundary))


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_reset_during_a_pending_pose_computation_leaves_no_trace(policy_type):
    policy, obs_fn = X_POLICIES[policy_type]()
    k = policy.config.n_action_steps
    for t in range(k):  # one full chunk, so the second chunk has a past
        policy.select_action(obs_fn(2, seed=t))
    assert policy.interaction.history.num_filled.tolist() == [k, k]  # chunk 1 is in before the gate
    release, finished = _gated_pose_branch(policy)
    policy.select_action(obs_fn(2, seed=k))  # chunk 2 is pending on the background thread
    policy.reset()
    release.set()
    assert policy.current_pose is None and policy.interaction.history.actions is None
    seen = []
    real = policy.generate_actions

    def spy(obs, past_actions, past_poses, has_past, noise=None):
        seen.append(has_past.clone())
        return real(obs, past_actions, past_poses, has_past, noise=noise)

    policy.generate_actions = spy
    policy.select_action(obs_fn(2))
    assert finished.wait(timeout=30)  # the discarded job ran to its end in the background ...
    assert not seen[0].any()  # ... and the new episode's first chunk still has no past
    assert policy.interaction.history.num_filled.tolist() == [k, k]  # only the new chunk is in it


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_a_failing_pose_head_surfaces_at_the_next_chunk_and_clears_the_history(policy_type):
    policy, obs_fn = X_POLICIES[policy_type]()
    k = policy.config.n_action_steps
    for t in range(k):
        policy.select_action(obs_fn(2, seed=t))
    assert policy.interaction.history.num_filled.tolist() == [k, k]  # chunk 1 is in before the break

    def broken(cond, generator=None, noise=None):
        raise ValueError("pose head exploded")

    policy.interaction.pose_head.sample = broken
    policy.select_action(obs_fn(2, seed=k))  # the action of chunk 2 still comes back
    for t in range(1, k):
        policy.select_action(obs_fn(2, seed=k + t))  # the rest of chunk 2 comes from the queue
    with pytest.raises(RuntimeError, match="pose head exploded"):
        policy.current_pose  # noqa: B018  (the diagnostics ask first)
    with pytest.raises(RuntimeError, match="pose branch of the previous chunk failed.*pose head exploded"):
        policy.select_action(obs_fn(2, seed=2 * k))  # chunk 3 needs chunk 2's poses
    # Nothing stale is left: the history is empty and the next chunk has no past.
    assert policy.interaction.history.actions is None and policy.current_pose is None
    _, _, has_past = policy.interaction.past(obs_fn(2)["observation.state"])
    assert not has_past.any()


def test_inline_pose_branch_raises_where_it_fails():
    policy, obs_fn = _x_dp3(async_pose_branch=False)
    policy.interaction.pose_head.sample = lambda cond, generator=None, noise=None: 1 / 0
    with pytest.raises(ZeroDivisionError):
        policy.select_action(obs_fn(2))
    assert policy.interaction.history.actions is None


def test_a_batch_size_change_with_a_chunk_pending_is_still_an_error():
    policy, obs_fn = _x_dp3()
    for t in range(policy.config.n_action_steps):
        policy.select_action(obs_fn(2, seed=t))
    with pytest.raises(ValueError, match="batch size changed from 2 to 3"):
        policy.select_action(obs_fn(3))


def test_a_copy_taken_with_a_chunk_in_flight_has_the_complete_history():
    policy, obs_fn = _x_dp3()
    release, _ = _gated_pose_branch(policy)
    policy.select_action(obs_fn(2))
    threading.Timer(0.2, release.set).start()
    clone = copy.deepcopy(policy)  # waits for the pending chunk instead of copying a running job
    assert clone.interaction.history.num_filled.tolist() == [8, 8]
    assert torch.equal(clone.interaction.history.poses, policy.interaction.history.poses)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
def test_switch_on_and_off_agree_on_cuda(policy_type):
    background, obs_fn = X_POLICIES[policy_type](async_pose_branch=True)
    inline, _ = X_POLICIES[policy_type](async_pose_branch=False)
    inline.load_state_dict(background.state_dict())
    background, inline = background.to("cuda"), inline.to("cuda")

    def cuda_obs(batch, seed=0):
        return {k: v.cuda() for k, v in obs_fn(batch, seed=seed).items()}

    steps = 3 * background.config.n_action_steps
    got, want = _episode(background, cuda_obs, steps), _episode(inline, cuda_obs, steps)
    for t in range(steps):
        assert torch.equal(got[0][t], want[0][t]) and torch.equal(got[1][t], want[1][t]), f"step {t}"


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork")
def test_a_forked_child_gets_its_own_worker():
    """Only the forking thread survives a fork: a child must not queue jobs on its parent's dead worker."""
    import multiprocessing

    policy, obs_fn = _x_dp3()
    policy.select_action(obs_fn(2))  # the parent's worker thread exists now
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child_rollout, args=(policy, queue))
    child.start()
    child.join(timeout=60)
    if child.is_alive():  # hung on the parent's worker
        child.kill()
    assert child.exitcode == 0 and queue.get(timeout=5) == [8, 8]


def _child_rollout(policy, queue) -> None:
    torch.set_num_threads(1)  # as DataLoader workers do: the parent's OpenMP pool does not survive a fork
    policy.reset()
    for t in range(9):  # two chunks: the second settles the first one's pose job
        policy.select_action(env_obs(2, seed=t))
    queue.put(policy.interaction.history.num_filled.tolist())
