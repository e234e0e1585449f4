"""The training window of an X- policy: which frames one sample loads, and how it splits into the
past chunk (the condition) and the target chunk (docs/design.md, "Time indexing")."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass(frozen=True)
class ChunkWindow:
    """Frame offsets (relative to the current frame t) of one X- training sample.

    Conditions are ``[t-N, t)``; targets are ``[t + target_start, t + target_start + H)`` where
    ``target_start = 1 - n_obs_steps`` (DP3 and LeRobot's diffusion policy predict from the first
    observation frame). Both are cut from one contiguous window that the data loader fetches for
    ``action`` and ``observation.object_pose``.
    """

    n_cond_steps: int
    target_start: int
    horizon: int

    @property
    def start(self) -> int:
        return min(-self.n_cond_steps, self.target_start)

    @property
    def indices(self) -> list[int]:
        """Frame offsets to load: ``range(start, target_start + horizon)``."""
        return list(range(self.start, self.target_start + self.horizon))

    def split(self, window: Tensor) -> tuple[Tensor, Tensor]:
        """(B, W, D) window -> (past (B, N, D), target (B, H, D))."""
        if window.shape[1] != len(self.indices):
            raise ValueError(
                f"expected a window of {len(self.indices)} frames (offsets {self.start}..{self.indices[-1]}), got "
                f"{window.shape[1]}: the dataset was not loaded with this policy's delta indices"
            )
        c0 = -self.n_cond_steps - self.start
        t0 = self.target_start - self.start
        return window[:, c0 : c0 + self.n_cond_steps], window[:, t0 : t0 + self.horizon]

    def split_flags(self, flags: Tensor) -> tuple[Tensor, Tensor]:
        """(B, W) per-frame flags (e.g. ``*_is_pad``) -> (past (B, N), target (B, H))."""
        past, target = self.split(flags.unsqueeze(-1))
        return past.squeeze(-1), target.squeeze(-1)

    def has_past(self, is_pad: Tensor) -> Tensor:
        """(B, W) padding flags -> (B,) True where no conditional step falls outside the episode."""
        return ~self.split_flags(is_pad)[0].any(dim=1)
