"""MuJoCo's offscreen rendering default, set once: ``MUJOCO_GL=egl`` unless the user chose another.

MuJoCo reads ``MUJOCO_GL`` when it is first imported, so this must run before anything imports
mujoco: the package's ``__init__`` imports this module first, and every module of the package is
imported after its package. EGL renders headless on the CPU (Mesa) and on GPUs; set
``MUJOCO_GL=osmesa`` or ``glfw`` yourself to use another backend.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
