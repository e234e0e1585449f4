"""The env layer: ``x_metaworld``, ``x_adroit`` and ``x_fetch`` EnvConfigs, their gym envs, the shared
observation builder and the task tables.

Import-free on purpose (``import lerobot_ximitator.envs.x_metaworld_config`` registers the env type
without loading mujoco); see :mod:`.observation` (the one builder), :mod:`.x_metaworld` and :mod:`.tasks`
(MetaWorld), :mod:`.x_robotics` and :mod:`.robotics_tasks` (Adroit, Fetch),
:mod:`.fetch_expert` and :mod:`.adroit_expert` (the recorder's scripted experts).
"""
