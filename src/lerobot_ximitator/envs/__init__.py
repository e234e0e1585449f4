"""The env layer: the ``x_metaworld``, ``x_adroit`` and ``x_fetch`` env types, their gym envs, task tables
and scripted experts. Observations come from :mod:`lerobot_ximitator.observation` (the one builder).

* MetaWorld: :mod:`.tasks` (targets, difficulty groups, experts), :mod:`.metaworld_sim` (the raw env and
  its scene), :mod:`.x_metaworld` (the gym env), :mod:`.x_metaworld_config` (``--env.type=x_metaworld``);
* Adroit and Fetch: :mod:`.robotics_tasks`, :mod:`.x_robotics`, :mod:`.x_robotics_config`,
  :mod:`.fetch_expert`, :mod:`.adroit_expert`;
* shared: :mod:`.point_cloud_env` (the gym env base), :mod:`.env_config` (the EnvConfig mixin),
  :mod:`.families` (one table of the env families for the recorder and the reproduce runner).

Import-free on purpose (``import lerobot_ximitator.envs.x_metaworld_config`` registers the env type
without loading mujoco).
"""
