import glob
import os
import signal
import subprocess
import sys
import threading

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = [
    "--critic-hidden-dim",
    "32",
    "--actor-hidden-dim",
    "32",
    "--batch-size",
    "32",
    "--curriculum-pool-size",
    "20",
    "--num-curriculum-goals",
    "5",
    "--curriculum-update-frequency",
    "2",
    "--eval-frequency",
    "200",
    "--num-eval-episodes",
    "2",
    "--total-timesteps",
    "600",
    "--learning-starts",
    "100",
    "--random-steps",
    "50",
    "--log-frequency",
    "200",
]

# the same tiny sizes as keyword arguments of Args, for in-process train() calls
TINY_KW = dict(
    critic_hidden_dim=32,
    actor_hidden_dim=32,
    batch_size=32,
    curriculum_pool_size=20,
    num_curriculum_goals=5,
    curriculum_update_frequency=2,
    eval_frequency=200,
    num_eval_episodes=2,
    learning_starts=100,
    random_steps=50,
    log_frequency=100,
    torch_deterministic=True,
)


CURRICULUM_SIZE_FLAGS = ("--curriculum-pool-size", "--num-curriculum-goals", "--curriculum-update-frequency")


def without_curriculum_flags(flags):
    """TINY minus its curriculum sizes (the oracle refuses curriculum flags)."""
    out, skip = [], False
    for f in flags:
        if skip:
            skip = False
        elif f in CURRICULUM_SIZE_FLAGS:
            skip = True
        else:
            out.append(f)
    return out


def run_script(script, args, cwd, timeout=300):
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=ROOT)
    return subprocess.run(
        [sys.executable, os.path.join(ROOT, script)] + args,
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# the signals a run catches while it goes (run_bookkeeping.StopSignals), and gives back after
HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)


def run_main(module, args, cwd, monkeypatch, capsys):
    """A script's main() with these flags, in this test process, from ``cwd``: what
    ``python <script> <args>`` runs, less the new interpreter's few seconds of imports (torch's
    among them), which the smoke runs of every env and variant would pay 28 times over. Returns what
    it printed. The subprocess tests (run_script) keep the command line as users type it."""
    monkeypatch.chdir(cwd)
    capsys.readouterr()
    before = [signal.getsignal(s) for s in HANDLED_SIGNALS], threading.excepthook
    module.main(args)
    assert ([signal.getsignal(s) for s in HANDLED_SIGNALS], threading.excepthook) == before, "main() left a handler"
    return capsys.readouterr().out


def read_events(cwd):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = glob.glob(os.path.join(cwd, "runs", "*"))
    assert len(runs) == 1, runs
    ea = EventAccumulator(runs[0], size_guidance={"scalars": 0, "images": 0})
    ea.Reload()
    scalars = {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}
    return scalars, ea.Tags()["images"], runs[0]


def read_attempts(run_dir):
    """attempts.csv of a run: [(mode, succeeded, length)] in the order the attempts ended."""
    import csv

    with open(os.path.join(run_dir, "attempts.csv")) as f:
        return [(r["mode"], r["succeeded"] == "1", int(r["length"])) for r in csv.DictReader(f)]


def read_scalars(run_dir):
    """Every tensorboard scalar of a run: {tag: [(step, value)]}."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}
