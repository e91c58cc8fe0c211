"""The results pages under docs/results/ say what the committed data says.

- A table that ``python -m benchmarks.reproduce --plot`` generates is regenerated from the committed
  csv files (``--from figures/<x>_eval``) and must appear in its page verbatim, line for line, as one
  block; only its headings sit two levels deeper (``#`` -> ``###``), under the page's own.
- The FetchPush page's tables (runs still going, and two earlier 2e5-step runs) are computed here,
  from ``figures/fetchpush_eval/`` and ``figures/main_eval/``, and must appear in the page as computed.

When the data changes, a test here fails until the page is updated.  ``python
tests/test_results_pages.py`` prints the FetchPush blocks to paste (``--write`` puts them into the page, and
redraws the figure of a page whose runs are still going and puts its table between the page's markers).
"""

from __future__ import annotations

import json
import os
import re
import sys

import numpy as np
import pytest
from helpers import ROOT

if ROOT not in sys.path:  # run as a script: the project's modules import from the repository root
    sys.path.insert(0, ROOT)

DOCS = os.path.join(ROOT, "docs")

# page -> (the reproduce options that select its figure's runs, the folder of their committed logs):
# the page shows the table that `python -m benchmarks.reproduce <options> --plot --from <folder>
# --figures-dir figures` writes as figures/<figure>.md, and that command
GENERATED = {
    "results/point-u-maze-ablation.md": (
        "--figure ablation --scale cpu --env-ids PointUMaze --variants ibc naive ibc-no-bidirectional --seeds 1 2 3",
        "figures/ablation_eval",
    ),
    "results/c-study.md": ("--figure c-study --scale cpu --seeds 1 2 3", "figures/c_study_eval"),
    "results/earl.md": ("--figure earl --scale cpu --seeds 1 2 3", "figures/earl_eval"),
    "results/fetchpush.md": (
        "--figure fetchpush --scale cpu --variants ibc naive oracle --seeds 1",
        "figures/fetchpush_eval",
    ),
    # the door's two ablations (runs still going) beside IBC and naive RL of the EARL campaign
    "results/door-ablations.md": (
        "--figure door-auxiliary --scale cpu --seeds 1 2",
        "figures/door_auxiliary_eval figures/earl_eval",
    ),
}
# a page whose runs are still going holds its generated table between these markers, and --write
# redraws its figure and puts the fresh table there
GENERATED_BEGIN, GENERATED_END = "<!-- generated: {} -->", "<!-- end: {} -->"


def redraw_command(page: str) -> str:
    options, folder = GENERATED[page]
    return f"python -m benchmarks.reproduce {options} --plot --from {folder} --figures-dir figures"


# the pages of this test (and the other pages they link to must exist)
PAGES = [
    "environments.md",
    "long-runs.md",
    "reproducing.md",
    "benchmarks.md",
    "departures.md",
    "results/point-u-maze-ablation.md",
    "results/c-study.md",
    "results/earl.md",
    "results/fetchpush.md",
    "results/door-ablations.md",
]

FETCHPUSH_PAGE = "results/fetchpush.md"
FETCHPUSH_RUNS = (
    "FetchPush__ibc__cpu__s1",
    "FetchPush__naive__cpu__s1",
    "FetchPush__oracle__cpu__s1",
    "FetchPush__ibc__cpu__s1__89a2b0",  # the diagnostic with --min-temperature 0.05
)
LABELS = dict(
    zip(FETCHPUSH_RUNS, ("IBC, seed 1", "naive RL, seed 1", "oracle RL, seed 1", "IBC with α ≥ 0.05, seed 1"))
)
FETCHPUSH_2E5_RUNS = ("FetchPush__ibc__cpu__s1__30cd04", "FetchPush__ibc__cpu__s2__30cd04")
WINDOW = 50_000  # the last steps whose evaluations are averaged (ten evaluations at the runs' 5000-step frequency)
MOVED = 0.01  # m: a forward attempt "moved the block" when phi_f (the block's position) ended this far from its start
AT_LIMIT = 0.01  # m: the block is "at a limit" when its x or y lies this close to the end of its slide joint's range
PERIOD = 100_000  # steps of a row of the start table: the training env's hard-reset horizon on FetchPush
SOON = (
    10_000  # steps: the first steps after a hard reset, where the pinned table counts the attempts that moved the block
)
EXPLORATION_STEPS = (5_000, 10_000, 20_000, 50_000, 100_000, 500_000)  # rows of the exploration table


def read_page(page: str) -> str:
    with open(os.path.join(DOCS, page), encoding="utf-8") as f:
        return f.read()


def demoted(table: str) -> str:
    """A generated table as its page shows it: every heading two levels deeper."""
    return "\n".join("##" + line if line.startswith("#") else line for line in table.splitlines())


def seed_of(run_name: str) -> int:
    return int(re.search(r"__s(\d+)", run_name).group(1))


def met_at_start(env_id: str, seed: int, evaluations: int, episodes: int = 20) -> np.ndarray:
    """Per evaluation of a run, the share of its episodes whose goal is met where the episode
    starts: the success rate of a policy that never moves the object.  The scripts' evaluation env
    (seed = run seed + 10,000, ``episodes`` resets per evaluation) is only reset, never stepped."""
    from benchmarks.bench_envs import met_at_reset

    return met_at_reset(env_id, evaluations * episodes, seed).reshape(evaluations, episodes).mean(axis=1)


def eval_cells(run_name: str, e: dict) -> list:
    """A run's evaluation cells: where they reach, the mean over the last WINDOW steps, the best (and
    the share of that evaluation's episodes whose goal is met at the start, its floor), D(A) at the
    last one, and how many evaluations equal their floor."""
    steps, success = e["step"].astype(int), e["success_rate"]
    last = success[steps > steps[-1] - WINDOW]
    best = int(np.argmax(success))
    floor = met_at_start("FetchPush", seed_of(run_name), len(steps))
    same = int(np.sum(np.isclose(success, floor)))
    return [
        f"{steps[-1]:,}",
        f"{last.mean():.2f} ({len(last)} evaluations)",
        f"{success[best]:.2f} ({steps[best]:,}; floor {floor[best]:.2f})",
        f"{e['deployed_policy_metric'][-1]:,.0f}",
        f"{same} of {len(steps)}",
    ]


def attempt_columns(path: str):
    """A run's attempts.csv, and per attempt: it ran (was not met at its first step), it is a
    forward attempt that ran, the block's start (x, y, z), and it moved the block more than MOVED."""
    from benchmarks.logs import read_attempts_csv

    a = read_attempts_csv(path)
    ran = ~(a["succeeded"] & (a["length"] == 1) & ~a["auxiliary"])
    start = np.stack([a[f"start_{i}"] for i in range(3)], axis=1)
    end = np.stack([a[f"end_{i}"] for i in range(3)], axis=1)
    return a, ran, ran & ~a["auxiliary"], start, np.linalg.norm(end - start, axis=1) > MOVED


def at_a_limit(start: np.ndarray) -> np.ndarray:
    """Per attempt, whether the block's start (x, y) lay within AT_LIMIT of an end of its slide
    joints' ranges, read from the env (block_box_world)."""
    import envs_reset_free

    env = envs_reset_free.make_env("FetchPush")
    low, high = env.core.env.block_box_world()[:, :2]
    env.close()
    return ((start[:, :2] < low + AT_LIMIT) | (start[:, :2] > high - AT_LIMIT)).any(axis=1)


def share(of: np.ndarray, among: np.ndarray) -> str:
    """The percentage of the attempts ``among`` that are also ``of`` ("—" when there are none)."""
    return f"{100 * (of & among).sum() / among.sum():.1f} %" if among.any() else "—"


def fetchpush_starts(eval_dir: str = os.path.join(ROOT, "figures", "fetchpush_eval")) -> str:
    """Where the runs' forward attempts start, per PERIOD steps: how many ran, reached their goal and
    moved the block, how many started with the block at a limit of its cage (within AT_LIMIT of the
    end of an x or y slide joint's range, read from the env), and the mean forward distance of the
    curriculum updates (curriculum.jsonl: mean_j ||g_f,j - g*_j|| / max_goal_distance)."""
    from run_bookkeeping import read_curriculum_log

    rows = []
    for name in FETCHPUSH_RUNS:
        a, _, forward, start, moved = attempt_columns(os.path.join(eval_dir, name + ".attempts.csv"))
        at_limit = at_a_limit(start)
        period = (a["step"] - 1) // PERIOD
        updates = read_curriculum_log(os.path.join(eval_dir, name + "_curriculum.jsonl"))

        windows = [(f"{p * PERIOD // 1000}k-{(p + 1) * PERIOD // 1000}k", p) for p in range(period.max() + 1)]
        for label, p in windows + [("all", None)]:
            in_p = forward & (period == p if p is not None else True)
            distances = [u["stats"]["forward_distance"] for u in updates if p is None or u["step"] // PERIOD == p]
            if in_p.any():
                rows.append(
                    f"| `{name}` | {label} | {int(in_p.sum()):,} | {share(a['succeeded'], in_p)} "
                    f"| {share(moved, in_p)} | {share(at_limit, in_p)} "
                    f"| {share(moved, in_p & at_limit)} | {share(moved, in_p & ~at_limit)} | "
                    + (f"{np.mean(distances):.2f} ({len(distances)} updates) |" if distances else "— |")
                )
    return "\n".join(
        [
            "| run | steps | forward attempts that ran | reached their goal | moved the block > 1 cm "
            "| started with the block within 1 cm of a limit of its cage | moved it, of those at a limit "
            "| moved it, of those away from the limits | curriculum: forward distance |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


DOOR_PAGE = "results/door-ablations.md"
DOOR_RUNS = ("SawyerDoor__ibc-no-bidirectional__cpu__s1", "SawyerDoor__ibc-no-auxiliary__cpu__s1")
SHUT = 0.1  # m: the door is "shut" at an attempt's start when the handle lies this close to the closed target


def door_starts(eval_dir: str = os.path.join(ROOT, "figures", "door_auxiliary_eval")) -> str:
    """Per PERIOD steps of each door ablation run: its forward attempts, the share that started with the
    door shut (the handle within SHUT of the closed target, the evaluation goal) and with it at rho_0
    (open, within the forward threshold), the share met at their first step, and of those that ran from
    a shut door, the share that reached their goal and the share after which it was still shut; then
    the forward agent's share of the env steps (its updates: only the acting agent updates), and how
    often the auxiliary attempts reached their goal or moved the handle more than MOVED, and their
    mean length."""
    import envs_reset_free
    from benchmarks.logs import read_attempts_csv

    env = envs_reset_free.make_env("SawyerDoor")
    closed = env.sample_eval_goal()
    env.close()
    task = envs_reset_free.get_task("SawyerDoor")
    rows = []
    for name in DOOR_RUNS:
        path = os.path.join(eval_dir, name + ".attempts.csv")
        if not os.path.exists(path) or not read_attempts_csv(path):  # not started, or no attempt ended yet
            continue
        a, ran, forward, start, moved = attempt_columns(path)
        end = np.stack([a[f"end_{i}"] for i in range(3)], axis=1)
        shut, shut_after = (np.linalg.norm(x - closed, axis=1) <= SHUT for x in (start, end))
        at_rho0 = a["start_to_rho0"] <= task.threshold_f
        period, last = (a["step"] - 1) // PERIOD, int(a["step"].max())
        for p in range(period.max() + 1):
            inside = period == p
            starts = inside & ~a["auxiliary"]
            steps = a["length"][inside]
            high = (p + 1) * PERIOD
            until = f"{high // 1000}k" if last > high - task.attempt_length else f"{last:,} (so far)"
            rows.append(
                f"| `{name}` | {p * PERIOD // 1000}k-{until} | {int(starts.sum()):,} "
                f"| {share(shut, starts)} | {share(at_rho0, starts)} | {share(~ran, starts)} "
                f"| {share(a['succeeded'], forward & inside & shut)} | {share(shut_after, forward & inside & shut)} "
                f"| {steps[~a['auxiliary'][inside]].sum() / steps.sum():.2f} "
                f"| {share(a['succeeded'], inside & a['auxiliary'])} | {share(moved, inside & a['auxiliary'])} "
                + (
                    f"| {a['length'][inside & a['auxiliary']].mean():.0f} |"
                    if (inside & a["auxiliary"]).any()
                    else "| — |"
                )
            )
    return "\n".join(
        [
            "| run | steps | forward attempts | door shut at the start | door open (at ρ_0) at the start "
            "| met at their first step | reached their goal, of those that ran from a shut door "
            "| door still shut at their end, of those | forward agent's share of the env steps "
            "| auxiliary attempts that reached their goal | moved the handle > 1 cm | their mean length (steps) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


# the door's deployed-policy table: its columns (heading, folder of figures/, run name), the two
# ablations beside the IBC and naive runs of the EARL campaign they are compared with
DOOR_COMPARED = (
    ("IBC w/o bidirectional s1", "door_auxiliary_eval", "SawyerDoor__ibc-no-bidirectional__cpu__s1"),
    ("IBC w/o auxiliary s1", "door_auxiliary_eval", "SawyerDoor__ibc-no-auxiliary__cpu__s1"),
    ("IBC s1", "earl_eval", "SawyerDoor__ibc__cpu__s1"),
    ("IBC s2", "earl_eval", "SawyerDoor__ibc__cpu__s2"),
    ("naive RL s1", "earl_eval", "SawyerDoor__naive__cpu__s1"),
)


def door_deployed(figures: str = os.path.join(ROOT, "figures")) -> str:
    """Per PERIOD steps, each door run's mean evaluation success over the evaluations in (start, end]
    of the period (the evaluation at step 0 is left out: no policy has trained), and over the last
    WINDOW steps it reached (the window the EARL page compares runs by); a period the run has not
    finished is marked with the step it reached."""
    from benchmarks.logs import read_eval_csv

    runs = [read_eval_csv(os.path.join(figures, folder, name + ".csv")) for _, folder, name in DOOR_COMPARED]
    periods = max(int(e["step"].max()) for e in runs) // PERIOD + 1

    def cell(e, low, high):
        steps, success = e["step"].astype(int), e["success_rate"]
        inside = (steps > low) & (steps <= high)
        if not inside.any():
            return "—"
        mean = f"{success[inside].mean():.2f}"
        return mean if steps.max() >= high else f"{mean} (to {steps.max() // 1000}k)"

    rows = [
        f"| {p * PERIOD // 1000}k–{(p + 1) * PERIOD // 1000}k | "
        + " | ".join(cell(e, p * PERIOD, (p + 1) * PERIOD) for e in runs)
        + " |"
        for p in range(periods)
        if any(e["step"].max() > p * PERIOD for e in runs)
    ]
    last = [cell(e, int(e["step"].max()) - WINDOW, int(e["step"].max())) for e in runs]
    reached = [f"{int(e['step'].max()) // 1000}k" for e in runs]
    return "\n".join(
        [
            "| steps | " + " | ".join(heading for heading, _, _ in DOOR_COMPARED) + " |",
            "|---|" + "---|" * len(DOOR_COMPARED),
            *rows,
            f"| last {WINDOW // 1000}k of the run | " + " | ".join(last) + " |",
            "| the run reached | " + " | ".join(reached) + " |",
        ]
    )


def fetchpush_probes(probe_dir: str = os.path.join(ROOT, "figures", "fetchpush_eval", "probes")) -> str:
    """What ``benchmarks/probe_attempts.py`` printed for each committed probe of a FetchPush run (its
    attempt_starts.jsonl, named <run>_from_<checkpoint step>.jsonl), recomputed from the file."""
    import envs_reset_free
    from benchmarks.probe_attempts import summary

    task, lines = envs_reset_free.get_task("FetchPush"), []
    for name in sorted(os.listdir(probe_dir)):
        with open(os.path.join(probe_dir, name)) as f:
            records = [json.loads(line) for line in f]
        run, step = name[: -len(".jsonl")].rsplit("_from_", 1)
        lines += [f"{run}, {len(records)} attempts from step {int(step):,}:", *summary(records, task), ""]
    return "```text\n" + "\n".join(lines[:-1]) + "\n```"


def fetchpush_pinned(eval_dir: str = os.path.join(ROOT, "figures", "fetchpush_eval")) -> str:
    """Per PERIOD steps of each reset-free run (no hard reset inside one): how many attempts of each
    agent moved the block more than MOVED, how many of those ended in the window's first SOON steps,
    the longest stretch of steps in which no attempt moved it (from the window's start or the end of
    an attempt that moved it to the start of the next one that did, or to where the window or the
    log ends), and the share of the attempts inside that stretch that started with the block within
    AT_LIMIT of a limit of its cage."""

    rows = []
    for name in FETCHPUSH_RUNS:
        with open(os.path.join(eval_dir, name + ".run_config.json")) as f:
            if json.load(f)["oracle"]:  # a true reset before every attempt: the block never stays put
                continue
        a, _, _, start, moved = attempt_columns(os.path.join(eval_dir, name + ".attempts.csv"))
        at_limit = at_a_limit(start)
        began = a["step"] - a["length"]
        for p in range(int((a["step"][-1] - 1) // PERIOD) + 1):
            lo, hi = p * PERIOD, min((p + 1) * PERIOD, int(a["step"][-1]))
            inside = (a["step"] > lo) & (a["step"] <= hi)
            m = inside & moved
            edges = [
                lo,
                *np.ravel(np.column_stack([began[m], a["step"][m]])),
                hi,
            ]  # still from edges[2k] to edges[2k+1]
            gaps = [(edges[i + 1] - edges[i], edges[i], edges[i + 1]) for i in range(0, len(edges), 2)]
            gap, since, until = max(gaps)
            still = inside & (began >= since) & (a["step"] <= until)
            rows.append(
                f"| `{name}` | {lo // 1000}k-{(p + 1) * PERIOD // 1000}k | {int(inside.sum()):,} "
                f"| {int((m & ~a['auxiliary']).sum()):,} | {int((m & a['auxiliary']).sum()):,} "
                f"| {int((m & (a['step'] <= lo + SOON)).sum()):,} | {int(gap):,} "
                f"| {share(at_limit, still)} of {int(still.sum()):,} |"
            )
    return "\n".join(
        [
            "| run | steps | attempts (both agents) | forward attempts that moved the block > 1 cm "
            "| auxiliary attempts that moved it | of all these, in the first 10k steps after the reset "
            "| the longest stretch no attempt moved it (steps) "
            "| attempts in it that started with the block at a limit |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


def fetchpush_exploration(eval_dir: str = os.path.join(ROOT, "figures", "fetchpush_eval")) -> str:
    """How fast the forward agent's exploration narrowed, against the block contacts it had had by
    then: at each of EXPLORATION_STEPS (and where the run's log ends), the forward agent's
    temperature, policy entropy and mean Q (the last values logged up to that step, in
    ``<run>.losses.csv``), and how many of its forward attempts so far ran and moved the block."""
    from benchmarks.logs import read_eval_csv

    rows = []
    for name in FETCHPUSH_RUNS:
        losses = read_eval_csv(os.path.join(eval_dir, name + ".losses.csv"))
        a, _, forward, _, moved = attempt_columns(os.path.join(eval_dir, name + ".attempts.csv"))
        logged = ~np.isnan(losses["forward_alpha"])
        last = int(losses["step"][logged][-1])
        for step in [s for s in EXPLORATION_STEPS if s < last] + [last]:
            i = np.flatnonzero(logged & (losses["step"] <= step))[-1]
            so_far = forward & (a["step"] <= step)
            rows.append(
                f"| `{name}` | {step:,} | {losses['forward_alpha'][i]:.4f} | {losses['forward_entropy'][i]:.2f} "
                f"| {losses['forward_q_mean'][i]:.1f} | {int(so_far.sum()):,} | {int((so_far & moved).sum()):,} |"
            )
    return "\n".join(
        [
            "| run | step | forward α | forward policy entropy (nats) | forward mean Q "
            "| forward attempts that ran, so far | of them moved the block > 1 cm |",
            "|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


def fetchpush_interim(eval_dir: str = os.path.join(ROOT, "figures", "fetchpush_eval")) -> str:
    """The FetchPush page's first block: one line saying how far the runs' evaluations reach,
    then per run its evaluations and its attempts (attempts.csv: forward attempts that ran, i.e.
    not met at their first step; of those, how many reached their goal and how many moved the block
    more than MOVED; the auxiliary agent's share of the attempts that ran)."""
    from benchmarks.logs import read_eval_csv

    rows, reach, finished = [], [], []
    for name in FETCHPUSH_RUNS:
        e = read_eval_csv(os.path.join(eval_dir, name + ".csv"))
        a, ran, forward, _, moved = attempt_columns(os.path.join(eval_dir, name + ".attempts.csv"))
        n = int(forward.sum())
        reached, shifted = int((forward & a["succeeded"]).sum()), int((forward & moved).sum())
        rows.append(
            f"| `{name}` | "
            + " | ".join(eval_cells(name, e))
            + f" | {int(a['step'][-1]):,} | {n:,} | {reached:,} ({100 * reached / n:.2f} %) "
            f"| {shifted:,} ({100 * shifted / n:.1f} %) | {(ran & a['auxiliary']).sum() / ran.sum():.2f} |"
        )
        with open(os.path.join(eval_dir, name + ".run_config.json")) as f:
            budget = json.load(f)["total_timesteps"]
        reach.append(f"{int(e['step'][-1]):,} of {budget:,} steps ({LABELS[name]})")
        finished.append(int(e["step"][-1]) >= budget)
    return "\n".join(
        [
            ("Evaluations" if all(finished) else "Interim: evaluations") + f" to {', '.join(reach)}.",
            "",
            "| run | evaluations to | eval success, mean of the last 50k steps | best eval (step; its floor) | D(A) "
            "| evals equal to the share of episodes whose goal is met at the start | attempts to "
            "| forward attempts that ran | reached their goal | moved the block > 1 cm "
            "| auxiliary share of the attempts that ran |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


def fetchpush_2e5(eval_dir: str = os.path.join(ROOT, "figures", "main_eval")) -> str:
    """The FetchPush page's table of the two earlier 2e5-step IBC runs (eval.csv only)."""
    from benchmarks.logs import read_eval_csv

    rows = []
    for name in FETCHPUSH_2E5_RUNS:
        e = read_eval_csv(os.path.join(eval_dir, name + ".csv"))
        rows.append(
            f"| `{name}` | "
            + " | ".join(eval_cells(name, e))
            + f" | {e['success_rate'][-5:].mean():.2f} | {e['auxiliary_ratio'][-1]:.2f} |"
        )
    return "\n".join(
        [
            "| run | evaluations to | eval success, mean of the last 50k steps | best eval (step; its floor) | D(A) "
            "| evals equal to the share of episodes whose goal is met at the start | mean of the last five evals "
            "| auxiliary ratio at the last eval |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
        ]
    )


@pytest.mark.parametrize("page", sorted(GENERATED))
def test_generated_table_is_in_its_page(page, tmp_path, monkeypatch):
    from benchmarks import reproduce

    options, folder = GENERATED[page]
    figure = options.split()[1]
    text = read_page(page)
    assert redraw_command(page) in text, f"docs/{page} does not show the command that redraws its figure"
    monkeypatch.chdir(ROOT)  # --from is relative to the repository, as the pages write it
    reproduce.main([*options.split(), "--plot", "--from", *folder.split(), "--figures-dir", str(tmp_path)])
    table = demoted((tmp_path / f"{figure}.md").read_text(encoding="utf-8"))
    lines = set(text.splitlines())
    missing = [line for line in table.splitlines() if line and line not in lines]
    assert not missing, f"docs/{page} lacks these lines of the generated {figure}.md:\n" + "\n".join(missing[:20])
    assert table.strip() in text, f"docs/{page} holds the lines of {figure}.md, but not as one block"


def fetchpush_blocks() -> dict:
    """The FetchPush page's computed blocks, by the name of their markers, in page order."""
    return dict(
        interim=fetchpush_interim(),
        starts=fetchpush_starts(),
        pinned=fetchpush_pinned(),
        exploration=fetchpush_exploration(),
        probes=fetchpush_probes(),
        **{"2e5": fetchpush_2e5()},
    )


def door_blocks() -> dict:
    """The door page's computed blocks, by the name of their markers."""
    return dict(starts=door_starts(), deployed=door_deployed())


def test_door_tables_are_the_committed_data():
    for block in door_blocks().values():
        assert block in read_page(DOOR_PAGE), (
            f"docs/{DOOR_PAGE} does not show what the committed csv files give; "
            f"python tests/test_results_pages.py --write updates it. Computed:\n{block}"
        )


def test_fetchpush_tables_are_the_committed_data():
    text = read_page(FETCHPUSH_PAGE)
    for block in fetchpush_blocks().values():
        assert block in text, (
            f"docs/{FETCHPUSH_PAGE} does not show what the committed csv files give; "
            f"python tests/test_results_pages.py --write updates it. Computed:\n{block}"
        )


def test_links_of_the_pages_resolve():
    """Every relative link and image of these pages points to a file that exists."""
    bad = []
    for page in PAGES:
        text = read_page(page)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = os.path.normpath(os.path.join(DOCS, os.path.dirname(page), target.split("#")[0]))
            if not os.path.exists(path):
                bad.append(f"docs/{page}: {target}")
    assert not bad, "\n".join(bad)


def replace_block(page: str, begin: str, end: str, block: str) -> None:
    """Put ``block`` between the marker comments ``begin`` and ``end`` of docs/<page>."""
    text = read_page(page)
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"docs/{page} has no {begin} ... {end} block")
    with open(os.path.join(DOCS, page), "w", encoding="utf-8") as f:
        f.write(pattern.sub(lambda _: f"{begin}\n\n{block}\n\n{end}", text))


def write_pages() -> None:
    """Replace the FetchPush page's computed blocks with fresh ones, and redraw the figure of each page
    whose generated table sits between markers (into figures/) and put its table there."""
    from benchmarks import reproduce

    for key, block in fetchpush_blocks().items():
        replace_block(FETCHPUSH_PAGE, f"<!-- computed: {key} -->", f"<!-- end: {key} -->", block)
    print(f"updated docs/{FETCHPUSH_PAGE}")
    for key, block in door_blocks().items():
        replace_block(DOOR_PAGE, f"<!-- computed: {key} -->", f"<!-- end: {key} -->", block)
    print(f"updated docs/{DOOR_PAGE}")
    for page, (options, folder) in GENERATED.items():
        figure = options.split()[1]
        begin, end = GENERATED_BEGIN.format(figure), GENERATED_END.format(figure)
        if begin not in read_page(page):
            continue
        os.chdir(ROOT)  # --from is relative to the repository, as the pages write it
        reproduce.main([*options.split(), "--plot", "--from", *folder.split(), "--figures-dir", "figures"])
        with open(os.path.join(ROOT, "figures", f"{figure}.md"), encoding="utf-8") as f:
            replace_block(page, begin, end, demoted(f.read()).strip())
        print(f"updated docs/{page}")


if __name__ == "__main__":
    if "--write" in sys.argv[1:]:
        write_pages()
    else:
        print(*fetchpush_blocks().values(), sep="\n\n")
