"""A simulated LeRobot robot with RealSense-like cameras, and a scripted teleoperator for it.

``--robot.type=x_metaworld_robot`` (:mod:`.x_metaworld_robot`) is a MetaWorld arm behind LeRobot's
``Robot`` API: RGB ``<cam>`` (H, W, 3) uint8 and depth ``<cam>_depth`` (H, W, 1) uint16 millimetres, an
end-effector state, absolute end-effector targets as actions. ``--teleop.type=x_metaworld_expert``
(:mod:`.x_metaworld_expert`) drives it with MetaWorld's scripted expert, so the stock
``lerobot-record`` records RGB-D demos and the stock ``lerobot-rollout`` deploys a policy on it,
without hardware (docs/robot.md).

Import-free on purpose: the config modules register the types cheaply (no mujoco); LeRobot finds the
device classes by its naming convention (``XMetaWorldRobotConfig`` -> ``x_metaworld_robot.XMetaWorldRobot``).
"""
