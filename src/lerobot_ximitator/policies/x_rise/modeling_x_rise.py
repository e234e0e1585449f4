"""X-RISE: RISE plus the bidirectional action-pose interaction (X-Imitator, paper section 3.3).

    memory = RISE's transformer encoder over the sparse point tokens      (once per observation)
    A_t = UNet_a( Decoder(memory, query = phi_a(P_prev)) )    RISE's action head
    P_t = UNet_p( Decoder(memory, query = phi_p(A_prev)) )    the pose head

In training, P_prev and A_prev are the noise-augmented ground-truth chunks ``[t-N, t)`` of the
sample; at inference they are the policy's own predictions for the steps it executed (its history),
so no pose estimator runs. A sample or a chunk without a full past uses RISE's readout (its learned
query). Everything beyond RISE comes from the shared core: :class:`~lerobot_ximitator.core.interaction.PoseActionInteraction` (phi,
Cond "readout", pose head, history) and :class:`DiffusionInteractionMixin` (joint loss, action
branch, windows, history bookkeeping, current_pose).
"""

from __future__ import annotations

from lerobot_ximitator.core.x_policy import DiffusionInteractionMixin
from lerobot_ximitator.policies.rise.modeling_rise import RISEPolicy
from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig


class XRISEPolicy(DiffusionInteractionMixin, RISEPolicy):
    config_class = XRISEConfig
    name = "x_rise"

    def __init__(self, config: XRISEConfig, **kwargs):
        super().__init__(config, **kwargs)
        self._build_interaction(config.dim_model)
