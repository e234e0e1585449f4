"""The names every layer shares: feature keys and dataset metadata files. Defined once, imported everywhere.

This module imports nothing from the package, so any layer (pose, core, encoders, envs, data,
policies) may import it.
"""

from __future__ import annotations

POINT_CLOUD = "observation.point_cloud"
"""Point cloud: float32 (P, 3) xyz or (P, 6) xyz + rgb in [0, 1], in the frame of the actions and poses."""

OBJECT_POSE = "observation.object_pose"
"""Target object poses: float32 (9n,), per object ``[tx, ty, tz, R00, R10, R20, R01, R11, R21]``.

A training target of X- policies, never a policy input (no pose estimator runs at inference)."""

DATASET_SIDECAR = "meta/ximitator.json"
"""File, relative to a dataset root, where this package's writers (recorder, converter) store what our
policies need besides LeRobot's metadata: the observation settings, the env, the tasks and targets, and
each episode's reset seed."""

LEGACY_DATASET_SIDECARS: tuple[str, ...] = ("meta/x_metaworld.json",)
"""Older names of :data:`DATASET_SIDECAR`, still read (recordings made before the rename)."""

CALIBRATION_FILE = "meta/calibration.json"
"""File, relative to a dataset root, with its depth cameras' calibration (``lerobot-ximitator-depth-to-cloud``
reads it when no ``--calibration`` is given; the recorder writes it for RGB-D recordings)."""
