"""lerobot-ximitator: X-Imitator policies (bidirectional action-pose interaction) for LeRobot.

Importing this package (LeRobot does it through the ``lerobot_policy_ximitator`` shim) registers
the policy types ``dp3``, ``x_dp3``, ``x_act``, ``rise`` and ``x_rise``, the env types ``x_metaworld``, ``x_adroit`` and
``x_fetch``, the robot type ``x_metaworld_robot`` and the teleoperator type ``x_metaworld_expert``, and installs the per-feature
data windows X- policies need (:mod:`lerobot_ximitator.data.windows`) and lerobot-eval's check that a
checkpoint fits its env before it is loaded (:mod:`lerobot_ximitator.eval_check`).
"""

# isort: off
from lerobot_ximitator import mujoco_gl as _mujoco_gl  # noqa: F401  (first: MUJOCO_GL before anything imports mujoco)

# isort: on
from lerobot_ximitator import eval_check as _eval_check
from lerobot_ximitator import processing as _processing  # noqa: F401  (registers the normaliser step)
from lerobot_ximitator.data import windows as _windows

# register the env types; need only lerobot (mujoco/metaworld/gymnasium_robotics load lazily)
from lerobot_ximitator.envs import x_metaworld_config as _x_metaworld_config  # noqa: F401
from lerobot_ximitator.envs import x_robotics_config as _x_robotics_config  # noqa: F401

# register the simulated robot and its scripted teleoperator (--robot.type / --teleop.type)
from lerobot_ximitator.envs.sim_robot import config_x_metaworld_expert as _expert_config  # noqa: F401
from lerobot_ximitator.envs.sim_robot import config_x_metaworld_robot as _robot_config  # noqa: F401
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig
from lerobot_ximitator.policies.x_act.configuration_x_act import XACTConfig
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config
from lerobot_ximitator.policies.x_rise.configuration_x_rise import XRISEConfig

_windows.install()
_eval_check.install()

__version__ = "0.1.0"
__all__ = ["DP3Config", "RISEConfig", "XACTConfig", "XDP3Config", "XRISEConfig", "__version__"]
