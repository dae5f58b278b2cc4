"""Test setup shared by the whole suite."""

import os

# MuJoCo picks its GL backend when first imported: headless EGL unless the caller chose.
os.environ.setdefault("MUJOCO_GL", "egl")
