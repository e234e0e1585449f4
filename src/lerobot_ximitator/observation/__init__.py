"""Observations, made the same way for recording, evaluation and (later) real cameras.

* :mod:`.config` - :class:`~.config.ObservationConfig` (``--obs.*`` / ``--env.obs.*``) and its checks;
* :mod:`.presets` - the presets and the tables behind them (states, cameras per env family);
* :mod:`.settings` - the dataset sidecar and the check that an eval env makes observations the way the
  training data was made;
* :mod:`.camera` - camera geometry: pixel rays, depth to points, the crop box;
* :mod:`.sampling` - farthest point sampling to P points;
* :mod:`.scene` - what an env hands the builder (its model, data and table entries);
* :mod:`.readers` - target poses and robot state read from a MuJoCo state;
* :mod:`.builder` - :class:`~.builder.MujocoObservationBuilder`, the one builder of every simulator.

Import-free on purpose: :mod:`.config`, :mod:`.presets`, :mod:`.scene` and :mod:`.settings` load
without mujoco; the env types import them to validate their flags cheaply.
"""
