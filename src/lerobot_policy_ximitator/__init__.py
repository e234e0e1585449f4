"""Discovery shim: LeRobot imports distributions named ``lerobot_policy_*``; this pulls in the real package."""

import lerobot_ximitator  # noqa: F401
