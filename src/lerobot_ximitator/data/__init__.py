"""Data tools: the MetaWorld demo recorder (:mod:`lerobot_ximitator.data.recorder`).

Kept import-free on purpose; import the submodules you need.
"""
