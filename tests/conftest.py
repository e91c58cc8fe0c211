import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for the tests that render
