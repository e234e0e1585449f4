"""MetaWorld env support: ``x_metaworld`` EnvConfig, its gym env, and the shared observation builder.

Import-free on purpose (``import lerobot_ximitator.envs.x_metaworld_config`` registers the env type
without loading mujoco); see :mod:`.observation`, :mod:`.x_metaworld`, :mod:`.tasks`.
"""
