"""X-DP3: DP3 plus the bidirectional action-pose interaction (X-Imitator, paper section 3.3).

    A_t = UNet_a( F_vis + phi_a(P_prev) )      the DP3 action head
    P_t = UNet_p( F_vis + phi_p(A_prev) )      a lightweight pose head

In training, P_prev and A_prev are the noise-augmented ground-truth chunks ``[t-N, t)`` of the
sample; at inference they are the policy's own predictions for the steps it executed (its
history), so no pose estimator runs. A sample or a chunk without a full past uses F_vis alone.
Everything beyond DP3 comes from the shared core: :class:`~lerobot_ximitator.core.interaction.PoseActionInteraction` (phi, Cond "add",
pose head, history) and :class:`DiffusionInteractionMixin` (joint loss, action branch, windows,
history bookkeeping, current_pose).
"""

from __future__ import annotations

from lerobot_ximitator.core.x_policy import DiffusionInteractionMixin
from lerobot_ximitator.policies.dp3.modeling_dp3 import DP3Policy
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config


class XDP3Policy(DiffusionInteractionMixin, DP3Policy):
    config_class = XDP3Config
    name = "x_dp3"

    def __init__(self, config: XDP3Config, **kwargs):
        super().__init__(config, **kwargs)
        self._build_interaction(self.feature_dim)
