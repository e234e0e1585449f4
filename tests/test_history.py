import pytest
import torch

from lerobot_ximitator.core.history import ChunkHistory


def cond(h: ChunkHistory, batch: int):
    return h.condition(batch, 2, 9, torch.device("cpu"), torch.float32)


def test_no_past_on_first_chunk():
    h = ChunkHistory(4)
    actions, poses, has_past = cond(h, 3)
    assert actions.shape == (3, 4, 2) and poses.shape == (3, 4, 9)
    assert not has_past.any() and (actions == 0).all()


def test_rows_are_isolated_and_window_is_last_n_steps():
    h = ChunkHistory(4)
    a = torch.arange(3 * 6 * 2, dtype=torch.float32).reshape(3, 6, 2)
    p = torch.arange(3 * 6 * 9, dtype=torch.float32).reshape(3, 6, 9)
    h.append(a, p)
    actions, poses, has_past = cond(h, 3)
    assert has_past.all()
    for row in range(3):
        assert torch.equal(actions[row], a[row, -4:]) and torch.equal(poses[row], p[row, -4:])


def test_fewer_executed_steps_than_n_rolls_over_chunks():
    h = ChunkHistory(5)
    first = torch.ones(2, 3, 2)
    h.append(first, torch.ones(2, 3, 9))
    assert not cond(h, 2)[2].any()  # 3 < 5 steps: still no full past
    h.append(2 * torch.ones(2, 3, 2), 2 * torch.ones(2, 3, 9))
    actions, _, has_past = cond(h, 2)
    assert has_past.all()
    assert actions[:, :, 0].tolist() == [[1, 1, 2, 2, 2]] * 2


def test_reset_clears():
    h = ChunkHistory(2)
    h.append(torch.ones(1, 2, 2), torch.ones(1, 2, 9))
    h.reset()
    actions, _, has_past = cond(h, 1)
    assert not has_past.any() and (actions == 0).all()
    # after reset a different batch size is fine
    h.append(torch.ones(4, 2, 2), torch.ones(4, 2, 9))
    assert cond(h, 4)[2].all()


def test_batch_size_change_without_reset_is_an_error():
    h = ChunkHistory(2)
    h.append(torch.ones(2, 2, 2), torch.ones(2, 2, 9))
    with pytest.raises(ValueError, match="reset"):
        cond(h, 3)
    with pytest.raises(ValueError, match="reset"):
        h.append(torch.ones(3, 2, 2), torch.ones(3, 2, 9))
