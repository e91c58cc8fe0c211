import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for the tests that render
# One torch thread per test process (and per script a test starts, which inherits it): the tests
# use tiny networks, for which a second thread gains nothing, and a thread that waits for a busy
# core (a training run beside the tests) slows every matmul down several times over.
os.environ.setdefault("OMP_NUM_THREADS", "1")
