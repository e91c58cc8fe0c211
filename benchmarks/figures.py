"""The figures and tables of ``reproduce --plot``, from the runs' logs (or the copies kept under
``--from DIR``), and the curriculum picture a training run logs to tensorboard: all the drawing of
the project, in one place.  matplotlib is imported only where something is drawn.

- ``plot``: success rate against env steps (mean over seeds, 95 % bootstrap band, one panel per env)
  and its table, ``<figures-dir>/<figure>.png`` and ``.md``;
- ``attempt_summaries``: per tenth of the budget, forward success and the auxiliary agent's share;
- ``plot_attempt_starts``: where forward attempts start, ``<figure>_starts.png``;
- ``plot_curriculum``: one run's curriculum goals at four moments, ``<figure>_curriculum.png``;
- ``curriculum_picture``: the curriculum's goals over the task's geometry, for tensorboard.
"""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING, Optional

import numpy as np

import envs_reset_free
import run_bookkeeping
from benchmarks.logs import curriculum_distances, log_path, logs_named, read_attempts_csv, read_eval_csv

if TYPE_CHECKING:  # the sweep's types, for the annotations only: the sweep imports this module
    from benchmarks.reproduce import Args, Run


VARIANT_LABELS = {
    "ibc": "IBC",
    "ibc-no-bidirectional": "IBC w/o bidirectional",
    "ibc-no-auxiliary": "IBC w/o auxiliary (not in the paper)",
    "naive": "w/o bidirectional & auxiliary (naive)",
    "naive-eval-goals": "naive, evaluation goals only (as EARL's)",
    "fbrl": "FBRL",
    "oracle": "oracle RL",
    "c-learning": "IBC with C-learning",
    "c-learning-curriculum": "IBC with C-learning + curriculum",
    "ibc-c0.3": "IBC, c = 0.3",
    "ibc-c0": "IBC, c = 0",
}


# Deployed-policy success rates that other groups published on the two EARL tasks, means over 5
# seeds, from the EARL benchmark's released evaluation numbers and RISC's released data.  Each
# entry is (low, high): where the two sources' means differ, the range between them.  Those
# baselines used their own network sizes and settings, not this project's, so the marks place our
# curves among published ones; they are not a comparison at equal settings.
# task -> [(method, sources, {env steps: (low, high)})]
PUBLISHED = {
    "SawyerDoor": [
        ("naive reset-free SAC", "EARL, RISC", {1_000_000: (0.08, 0.22), 2_000_000: (0.24, 0.26)}),
        ("FBRL, forward-backward", "EARL, RISC", {1_000_000: (0.10, 0.12), 2_000_000: (0.64, 0.92)}),
        ("episodic SAC with resets", "EARL, RISC", {1_000_000: (0.94, 1.00), 2_000_000: (1.00, 1.00)}),
        ("RISC, demo-free state of the art", "RISC", {1_000_000: (0.98, 0.98), 2_000_000: (0.98, 0.98)}),
    ],
    "TabletopManipulation": [
        ("naive reset-free SAC", "EARL, RISC", {1_000_000: (0.47, 0.58), 2_000_000: (0.46, 0.53)}),
        ("FBRL, forward-backward", "EARL, RISC", {1_000_000: (0.55, 0.68), 2_000_000: (0.79, 0.94)}),
        ("episodic SAC with resets", "EARL, RISC", {1_000_000: (0.78, 0.82), 2_000_000: (0.70, 0.80)}),
        ("RISC, demo-free state of the art", "RISC", {1_000_000: (0.99, 0.99), 2_000_000: (0.95, 0.95)}),
    ],
}


PUBLISHED_SOURCES = "EARL = EARL benchmark (released numbers)\nRISC = RISC (released data)"


EARL_MARKS = (250_000, 500_000, 1_000_000)  # the steps of the 'earl' table


# A deployed policy's success swings between 0 and 1 from one evaluation to the next on these
# tasks, so the 'earl' table also gives each run's mean over the evaluations in the last
# EARL_WINDOW steps up to each mark (10 evaluations at the campaign's 5000-step frequency)
EARL_WINDOW = 50_000


def bootstrap_ci(values: np.ndarray) -> tuple:
    """Mean and 95 % bootstrap CI over seeds (the mean itself when fewer than 2 seeds)."""
    m = float(np.mean(values))
    if len(values) < 2 or np.all(values == values[0]):
        return m, m, m
    from scipy.stats import bootstrap

    res = bootstrap((values,), np.mean, confidence_level=0.95, n_resamples=2000, random_state=0, method="percentile")
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high)


def fmt_range(low: float, high: float) -> str:
    return f"{low:.2f}" if low == high else f"{low:.2f}–{high:.2f}"


def fmt_over_seeds(vals: np.ndarray) -> str:
    """An 'earl' table cell: the mean over the seeds' values, their range and their number."""
    return f"{np.mean(vals):.2f} [{vals.min():.2f}–{vals.max():.2f}] (n={len(vals)})" if len(vals) else "—"


def draw_published(ax, env_id: str, x_max: float) -> list:
    """The published success rates of PUBLISHED as marks with bars over their range, side by side
    around 1M steps, and around 2M steps when the runs' axis reaches that far; returns the marks."""
    entries, marks = PUBLISHED.get(env_id, []), []
    x_max = max(x_max, 1_000_000)
    for k, ((method, sources, by_step), marker) in enumerate(zip(entries, "sDv^<>")):
        steps = [s for s in sorted(by_step) if s <= x_max]
        if not steps:
            continue
        xs = [s + (k - (len(entries) - 1) / 2) * 0.012 * x_max for s in steps]
        lows, highs = (np.array([by_step[s][j] for s in steps]) for j in (0, 1))
        mids = (lows + highs) / 2
        mark = ax.errorbar(
            xs,
            mids,
            yerr=[mids - lows, highs - mids],
            fmt=marker,
            color=str(0.15 + 0.17 * k),
            ms=4,
            capsize=3,
            lw=1,
            label=f"published: {method.split(',')[0]} ({sources})",
        )
        marks.append(mark)
    return marks


def plot(runs: list[Run], args: Args) -> None:
    """The figure (one panel per env) and its table.  Writes nothing when no run has an
    evaluation; both files are written under temporary names and then renamed, so an earlier
    figure is replaced only by a complete one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the auxiliary-ratio figure plots the share of auxiliary attempts, every other one eval success
    metric, label = (
        ("auxiliary_ratio", "auxiliary attempt ratio")
        if args.figure == "auxiliary-ratio"
        else ("success_rate", "eval success rate")
    )
    curves = {r: read_eval_csv(log_path(r.name, args, "eval.csv")) for r in runs}
    curves = {r: c for r, c in curves.items() if c and metric in c}
    if not curves:
        where = logs_named(args, "eval.csv")
        print(
            f"error: no evaluations to plot: none of the {len(runs)} runs has {metric} rows in {where}; "
            "nothing written",
            file=sys.stderr,
        )
        sys.exit(1)
    earl = args.figure == "earl"
    env_ids = list(dict.fromkeys(r.env_id for r in runs))
    variants = list(dict.fromkeys(r.variant for r in runs))
    fig, axes = plt.subplots(1, len(env_ids), figsize=(4.2 * len(env_ids), 3.4), squeeze=False)
    table = [f"# {args.figure} ({args.scale} scale)\n"]
    if earl:
        table.append(
            f"{label.capitalize()}, mean over seeds [min–max over seeds] (n = seeds with data at that "
            f"step), at the step and as each run's mean over its evaluations in the last {EARL_WINDOW:,} "
            "steps up to it; then the deployed-policy success rates published at 1,000,000 steps, means over 5 "
            "seeds from the EARL benchmark's released numbers and RISC's released data (a range spans the "
            "two sources' means; those baselines used their own network sizes and settings).\n"
        )
    else:
        table.append(f"{label.capitalize()}, mean over seeds [95 % bootstrap CI] (n = seeds with data at that step).\n")
    published = {}  # the published marks of every panel, by label, for the legend beside them
    for ax, env_id in zip(axes[0], env_ids):
        budget = next(r.total_timesteps for r in runs if r.env_id == env_id)
        marks = list(EARL_MARKS) if earl else [int(budget * f) for f in (0.25, 0.5, 1.0)]
        table += [
            f"\n## {env_id}\n",
            "| variant | " + " | ".join(f"{m:,} steps" for m in marks) + " |",
            "|---|" + "---|" * len(marks),
        ]
        x_max = budget
        lines = []  # this panel's curves: its own legend, as the seeds (n) differ between panels
        for variant in variants:
            cs = [c for r, c in curves.items() if r.env_id == env_id and r.variant == variant]
            if not cs:
                continue
            # every step some seed reached; a run cut short contributes up to where it got
            steps = sorted(set.union(*(set(c["step"].tolist()) for c in cs)))
            x_max = max(x_max, steps[-1])
            stats = [
                bootstrap_ci(np.array([c[metric][c["step"] == s][0] for c in cs if s in c["step"]])) for s in steps
            ]
            mean, lo, hi = (np.array(x) for x in zip(*stats))
            # a variant keeps its colour on every panel, whichever variants a panel lacks
            color = f"C{variants.index(variant)}"
            (line,) = ax.plot(steps, mean, color=color, label=f"{VARIANT_LABELS[variant]} (n={len(cs)})")
            lines.append(line)
            ax.fill_between(steps, lo, hi, color=color, alpha=0.2)
            cells = []
            for m in marks:
                vals = np.array([c[metric][c["step"] <= m][-1] for c in cs if c["step"][-1] >= m])
                if not len(vals):
                    cells.append("—")
                elif earl:
                    cells.append(fmt_over_seeds(vals))
                else:
                    mu, low, high = bootstrap_ci(vals)
                    cells.append(f"{mu:.2f} [{low:.2f}, {high:.2f}] (n={len(vals)})")
            table.append(f"| {VARIANT_LABELS[variant]} | " + " | ".join(cells) + " |")
            if earl:
                cells = []
                for m in marks:
                    window = [c[metric][(c["step"] > m - EARL_WINDOW) & (c["step"] <= m)] for c in cs]
                    vals = np.array([w.mean() for w, c in zip(window, cs) if c["step"][-1] >= m and len(w)])
                    cells.append(fmt_over_seeds(vals))
                label_w = f"{VARIANT_LABELS[variant]}, mean of the last {EARL_WINDOW // 1000}k steps' evals"
                table.append(f"| {label_w} | " + " | ".join(cells) + " |")
        if earl:
            for mark in draw_published(ax, env_id, x_max):
                published.setdefault(mark.get_label(), mark)
            for method, sources, by_step in PUBLISHED.get(env_id, []):
                cells = [fmt_range(*by_step[m]) if m == 1_000_000 and m in by_step else "—" for m in marks]
                table.append(f"| published: {method} ({sources}) | " + " | ".join(cells) + " |")
        if lines:
            # the EARL curves fill their panels: their legend goes under each
            where = dict(loc="upper center", bbox_to_anchor=(0.5, -0.2)) if earl else dict(loc="lower right")
            ax.legend(handles=lines, fontsize=7, **where)
        ax.set_title(env_id)
        ax.set_xlabel("environment steps")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(label)
    if earl:  # beside the panels, the published marks of every panel (they sit where the curves end)
        if axes[0][-1].get_legend() is not None:  # a second legend replaces the first: keep it drawn
            axes[0][-1].add_artist(axes[0][-1].get_legend())
        axes[0][-1].legend(
            handles=list(published.values()),
            labels=list(published),
            fontsize=7,
            loc="center left",
            bbox_to_anchor=(1.02, 0.5),
            title=PUBLISHED_SOURCES,
            title_fontsize=6,
        )
    fig.tight_layout()
    os.makedirs(args.figures_dir, exist_ok=True)
    png = os.path.join(args.figures_dir, f"{args.figure}.png")
    md = png[:-4] + ".md"
    if metric == "success_rate":
        table += run_summaries(curves)
    table += attempt_summaries(runs, args)
    table += plot_attempt_starts(runs, args)
    table += plot_curriculum(runs, args)
    fig.savefig(png + ".tmp", dpi=120, format="png", bbox_inches="tight" if earl else None)
    with open(md + ".tmp", "w") as f:
        f.write("\n".join(table) + "\n")
    os.replace(png + ".tmp", png)
    os.replace(md + ".tmp", md)
    print(f"wrote {png} and {md}", flush=True)


def run_summaries(curves: dict, threshold: float = 0.9) -> list:
    """The table's lines on each run apart: how far it got; its first evaluation above 0 and its
    first at or above ``threshold``, and how many of its evaluations from then on stayed there (a
    mean over seeds hides a policy that falls back); its best evaluation; its mean evaluation over
    the second half of its budget and over its last twentieth (a policy that swings from one
    evaluation to the next is judged better by a mean than by its last value); its last
    evaluation, and the deployed-policy metric D(A) at its last step (where the eval.csv has it)."""
    lines = [
        "\n## Each run\n",
        "Means over evaluations: from half the run's budget on (— until it gets there), and over its last "
        "twentieth of the budget up to the step it reached (50k steps of a 1M budget).\n",
        f"| run | steps | first eval > 0 | first eval ≥ {threshold} | evals ≥ {threshold} from then on "
        "| best eval (step) | mean eval from half the budget | mean eval over the last twentieth | last eval "
        "| D(A) at the last step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run, c in curves.items():
        success, steps = c["success_rate"], c["step"].astype(int)
        some = np.flatnonzero(success > 0)
        first_some = f"{steps[some[0]]:,} ({success[some[0]]:.2f})" if len(some) else "never"
        above = np.flatnonzero(success >= threshold)
        first = f"{steps[above[0]]:,}" if len(above) else "never"
        held = f"{int(np.sum(success[above[0] :] >= threshold))} of {len(success) - above[0]}" if len(above) else "—"
        best = int(np.argmax(success))  # the first of the best, where several tie
        second_half = success[steps >= run.total_timesteps // 2]
        from_half = f"{second_half.mean():.2f}" if len(second_half) else "—"
        last = f"{success[steps > steps[-1] - run.total_timesteps // 20].mean():.2f}"
        metric = f"{c['deployed_policy_metric'][-1]:,.0f}" if "deployed_policy_metric" in c else "—"
        lines.append(
            f"| `{run.name}` | {steps[-1]:,} | {first_some} | {first} | {held} | {success[best]:.2f} ({steps[best]:,}) "
            f"| {from_half} | {last} | {success[-1]:.2f} | {metric} |"
        )
    return lines


# An attempt's rows, per tenth of the budget.  A forward attempt "met at its first step" succeeded
# after one step: its goal was met already, or all but (draw_goal's fallback goal can be met at
# the start; the released code does the same).  Such attempts cost a step each but can be half
# of all forward attempts (the door at its open start, given the open target), so the success
# share counts only the attempts that ran, and the auxiliary agent's share is given both of the
# attempts that ran and of the env steps.
ATTEMPT_ROWS = (
    ("forward: reached the goal", "the share of the forward attempts that ran (not met at their first step)"),
    ("forward: met at the first step", "the share of all forward attempts"),
    ("auxiliary: share of attempts", "the auxiliary agent's share of the attempts that ran"),
    ("auxiliary: share of steps", "the auxiliary agent's share of the env steps"),
)


# and, for runs with a curriculum, its goals' distances (curriculum_distances), mean over the
# curriculum updates in the tenth
CURRICULUM_ROWS = (
    (
        "curriculum: forward goals to targets",
        "forward_distance",
        "the forward goals' mean distance to their targets (ρ_tar's points), divided by the task's largest goal "
        "distance, mean over the tenth's curriculum updates (runs with a curriculum only)",
    ),
    (
        "curriculum: auxiliary goals to ρ_0",
        "auxiliary_distance",
        "the same for the auxiliary goals and theirs (the goals of ρ_0's states)",
    ),
)


def met_at_first_step(a: dict) -> np.ndarray:
    """Per attempt of an attempts log ``a``: a forward attempt that succeeded after one step."""
    return a["succeeded"] & (a["length"] == 1) & ~a["auxiliary"]


def attempt_cells(a: dict, inside: np.ndarray) -> list:
    """The four ATTEMPT_ROWS values of the attempts ``inside`` (a mask over the arrays of ``a``)."""
    once = met_at_first_step(a)
    ran = inside & ~once
    forward = inside & ~a["auxiliary"]

    def share(part, whole):
        return f"{part.sum() / whole.sum():.2f}" if whole.sum() else "—"

    return [
        share(ran & ~a["auxiliary"] & a["succeeded"], ran & ~a["auxiliary"]),
        share(forward & once, forward),
        share(ran & a["auxiliary"], ran),
        share(np.where(inside & a["auxiliary"], a["length"], 0), np.where(inside, a["length"], 0)),
    ]


def ends_inside(low: int, high: int, reach: int, margin: int) -> str:
    """' (to N)' where a log that reaches step ``reach`` ends inside the tenth (low, high], more than
    ``margin`` before the tenth's end (an attempt log: its longest attempt; a curriculum log: its
    longest gap between updates); else ''."""
    return f" (to {fmt_steps(reach)})" if low < reach < high - margin else ""


def attempt_summaries(runs: list[Run], args: Args, bins: int = 10) -> list:
    """The table's lines on the runs' attempts, from their attempts.csv, per tenth of the budget
    (ATTEMPT_ROWS), and on their curriculum goals' distances where they have a curriculum
    (CURRICULUM_ROWS).  The switching rule runs the auxiliary agent only after a failed forward
    attempt, so its share falls towards 0 as forward attempts succeed: the paper's claim that the
    auxiliary agent fades out (Fig. fb-ratio).  [] when no run has an attempt log."""
    logs = {r: read_attempts_csv(log_path(r.name, args, "attempts.csv")) for r in runs}
    logs = {r: a for r, a in logs.items() if a}
    if not logs:
        return []
    distances = {r: curriculum_distances(r, args) for r in logs}
    lines = ["\n## Attempts\n", "Per tenth of the budget, attempts by the step they ended:\n"]
    lines += [f"- {label}: {meaning}" for label, meaning in ATTEMPT_ROWS]
    if any(distances.values()):
        lines += [f"- {label}: {meaning}" for label, _, meaning in CURRICULUM_ROWS]
    lines.append(
        "\nA cell is — where the run has no attempt (or curriculum update) in that tenth; '(to N)' marks the tenth "
        "in which a run's log ends, more than one attempt's length (or the longest gap between its curriculum "
        "updates) before the tenth's end.\n"
    )
    for env_id in dict.fromkeys(r.env_id for r in logs):
        budget = next(r.total_timesteps for r in logs if r.env_id == env_id)
        edges = [k * budget // bins for k in range(bins + 1)]
        lines += [
            f"\n### {env_id}\n",
            "| run | | " + " | ".join(f"{fmt_steps(a)}–{fmt_steps(b)}" for a, b in zip(edges, edges[1:])) + " |",
            "|---|---|" + "---|" * bins,
        ]
        for run, a in logs.items():
            if run.env_id != env_id:
                continue
            reach, longest = int(a["step"].max()), int(a["length"].max())
            columns = []
            for low, high in zip(edges, edges[1:]):
                inside = (a["step"] > low) & (a["step"] <= high)
                if not inside.any():
                    columns.append(["—"] * len(ATTEMPT_ROWS))
                    continue
                until = ends_inside(low, high, reach, longest)
                columns.append([cell + until for cell in attempt_cells(a, inside)])
            rows = [(label, [column[i] for column in columns]) for i, (label, _) in enumerate(ATTEMPT_ROWS)]
            c = distances[run]
            if c:  # as for the attempts: a log that stops short of a tenth's end by more than its longest gap
                reach, gap = int(c["step"].max()), int(np.diff(c["step"]).max(initial=0))
                for label, key, _ in CURRICULUM_ROWS:
                    cells = []
                    for low, high in zip(edges, edges[1:]):
                        inside = (c["step"] > low) & (c["step"] <= high)
                        values = c[key][inside & np.isfinite(c[key])]
                        until = ends_inside(low, high, reach, gap)
                        cells.append(f"{values.mean():.2f}{until}" if len(values) else "—")
                    rows.append((label, cells))
            for i, (label, cells) in enumerate(rows):
                name = f"`{run.name}`" if i == 0 else ""
                lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return lines


def fmt_steps(n: int) -> str:
    """A step count to three digits: 0, 500, 12.5k, 681k, 1M, 1.5M."""
    if n >= 999_500:
        return f"{n / 1e6:.3g}M"
    return f"{n / 1e3:.3g}k" if n >= 1000 else str(n)


def curriculum_moments(n: int) -> list:
    """The updates a curriculum figure shows of n: the first, a third, two thirds and the last."""
    return sorted({0, n // 3, (2 * n) // 3, n - 1}) if n else []


def plot_curriculum(runs: list[Run], args: Args) -> list:
    """The paper-style curriculum figure ``<figures-dir>/<figure>_curriculum.png``: for each env
    and variant, the first of its runs (in the grid's order) that has a curriculum log, its goals at four
    moments side by side over the task's geometry (draw_curriculum, the panels
    of tensorboard's curriculum/goals), and the normalised distances of its goals to their
    targets over the run.  Returns the lines it adds to the figure's table ([] and a note when no
    run has a curriculum log: nothing is drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    chosen = {}  # (env id, variant) -> (run, records): one seed of each variant, so that they compare
    for run in runs:
        if (run.env_id, run.variant) not in chosen:
            records = run_bookkeeping.read_curriculum_log(log_path(run.name, args, run_bookkeeping.CURRICULUM_LOG))
            if records:
                chosen[run.env_id, run.variant] = (run, records)
    if not chosen:
        where = logs_named(args, run_bookkeeping.CURRICULUM_LOG)
        print(f"no curriculum figure: none of the {len(runs)} runs has a curriculum log in {where}", flush=True)
        return []
    columns = 4
    rows = [(env_id, panel) for env_id, _ in chosen for panel in envs_reset_free.get_task(env_id).curriculum_panels]
    several = len({env_id for env_id, _ in chosen}) < len(chosen)  # some env shows more than one variant
    legend_rows = 3  # the figure's legend: every label of the geometry and the goals, 6 a row
    height = 2.45 * len(rows) + 0.3 + 0.16 * legend_rows
    fig = Figure(figsize=(2.3 * columns + 3.4, height), dpi=120)
    canvas = FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(rows), columns + 1, width_ratios=[1] * columns + [1.5], hspace=0.45, wspace=0.3)
    pairs, lines, row = [], ["\n## Curriculum\n"], 0
    for (env_id, variant), (run, records) in chosen.items():
        task = envs_reset_free.get_task(env_id)
        name = f"{env_id}, {VARIANT_LABELS[variant]}" if several else env_id
        moments = curriculum_moments(len(records))
        for p, panel in enumerate(task.curriculum_panels):
            for c, i in enumerate(moments):
                ax = fig.add_subplot(grid[row + p, c])
                step = records[i]["step"]
                title = f"{name}, step {step:,}\n{panel.title}" if p == 0 else panel.title
                pairs += draw_curriculum(ax, panel, records[i], marker_size=9.0, title=title)
                if c:
                    ax.set_ylabel("")
        ax = fig.add_subplot(grid[row : row + len(task.curriculum_panels), columns])
        steps = np.array([r["step"] for r in records])
        fwd = [np.array(r["forward_distances"], dtype=float) for r in records]  # null (non-finite) -> nan
        aux = [np.array(r["auxiliary_distances"], dtype=float) for r in records]
        for values, label, style in (
            ([np.nanmean(d) for d in fwd], "forward, mean", dict(color="red")),
            ([np.nanpercentile(d, 90) for d in fwd], "forward, p90", dict(color="red", ls="--")),
            ([np.nanmax(d) for d in fwd], "forward, max", dict(color="red", ls=":")),
            ([np.nanmean(d) for d in aux], "auxiliary, mean", dict(color="blue")),
        ):
            ax.plot(steps, values, label=label, lw=1.0, **style)
        for i in moments:
            ax.axvline(records[i]["step"], color="0.7", lw=0.6, zorder=0)
        ax.set_title(f"{run.name}: goal-to-target distance", fontsize=6)
        ax.set_xlabel("environment steps", fontsize=6)
        ax.set_ylabel("distance / max goal distance", fontsize=6)
        ax.set_ylim(bottom=0)
        ax.tick_params(labelsize=5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=5, loc="upper right")
        row += len(task.curriculum_panels)
        shown = ", ".join(f"{records[i]['step']:,}" for i in moments)
        lines.append(
            f"- {name}: `{run.name}`, {len(records)} curriculum updates; goals at steps {shown}; "
            f"mean normalised forward distance {np.nanmean(fwd[0]):.3f} at the first update, "
            f"{np.nanmean(fwd[-1]):.3f} at the last"
        )
    labels = len({label for _, label in pairs})
    curriculum_legend(fig, pairs, ncol=max(6, -(-labels // legend_rows)), fontsize=6)
    fig.subplots_adjust(left=0.05, right=0.98, top=1 - 0.3 / height, bottom=(0.3 + 0.16 * legend_rows) / height)
    png = os.path.join(args.figures_dir, f"{args.figure}_curriculum.png")
    canvas.print_png(png + ".tmp")
    os.replace(png + ".tmp", png)
    print(f"wrote {png}", flush=True)
    lines.insert(1, f"Curriculum figure: `{os.path.basename(png)}` (forward goals red, auxiliary goals blue).\n")
    return lines


def plot_attempt_starts(runs: list[Run], args: Args, bins: int = 10) -> list:
    """Where forward attempts start over training: ``<figures-dir>/<figure>_starts.png``, one panel per run
    whose attempts.csv has the ``start_to_rho0`` column, a box per tenth of the budget of the distance
    of each forward attempt's start, phi_f(s_0), to the nearest rho_0 goal (on the door: how far the
    handle is from closed when a forward attempt begins).  Returns the table's lines: per tenth, the
    share of forward attempts that start at rho_0 (within the forward threshold), the median
    distance, and how often forward attempts reached their goal from rho_0 and from elsewhere
    ([] when no run has the column: nothing is drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    logs = {r: read_attempts_csv(log_path(r.name, args, "attempts.csv")) for r in runs}
    logs = {r: a for r, a in logs.items() if "start_to_rho0" in a}
    if not logs:
        return []
    columns = min(len(logs), 3)
    n_rows = -(-len(logs) // columns)
    fig = Figure(figsize=(4.2 * columns, 3.0 * n_rows), dpi=120)
    canvas = FigureCanvasAgg(fig)
    lines = [
        "\n## Where forward attempts start\n",
        "Per tenth of the budget, forward attempts by the step they ended: the share that started at ρ_0 "
        "(their start within the task's forward threshold of a ρ_0 goal), the median distance of their start "
        "to the nearest ρ_0 goal (the task's goal units), and, of those that ran (not met at their first step), "
        "the share that reached their goal, from ρ_0 and from elsewhere (— where there is none).  Figure: "
        f"`{args.figure}_starts.png`.\n",
    ]
    for k, (run, a) in enumerate(logs.items()):
        task = envs_reset_free.get_task(run.env_id)
        edges = [i * run.total_timesteps // bins for i in range(bins + 1)]
        forward = ~a["auxiliary"]
        ran = ~met_at_first_step(a)  # as in the attempts table
        at_rho0 = a["start_to_rho0"] <= task.threshold_f
        boxes, cells = [], {key: [] for key in ("at", "median", "ok_at", "ok_away")}
        for low, high in zip(edges, edges[1:]):
            inside = forward & (a["step"] > low) & (a["step"] <= high)
            boxes.append(a["start_to_rho0"][inside])
            if not inside.any():
                for key in cells:
                    cells[key].append("—")
                continue
            cells["at"].append(f"{(at_rho0 & inside).sum() / inside.sum():.2f}")
            cells["median"].append(f"{np.median(a['start_to_rho0'][inside]):.3f}")
            for key, where in (("ok_at", inside & ran & at_rho0), ("ok_away", inside & ran & ~at_rho0)):
                cells[key].append(f"{a['succeeded'][where].mean():.2f} (n={where.sum()})" if where.any() else "—")
        ax = fig.add_subplot(n_rows, columns, k + 1)
        ax.boxplot(
            [b if len(b) else [np.nan] for b in boxes],
            positions=range(bins),
            widths=0.6,
            showfliers=False,
            medianprops=dict(color="C0"),
        )
        ax.axhline(task.threshold_f, color="0.5", lw=0.8, ls=":", label="forward threshold")
        ax.set_xticks(range(bins), [fmt_steps(e) for e in edges[1:]], fontsize=6, rotation=45)
        ax.set_title(f"{run.env_id}, {VARIANT_LABELS[run.variant]}, seed {run.seed}", fontsize=7)
        ax.set_xlabel("tenth of the budget, ending at step", fontsize=6)
        ax.set_ylabel(r"forward start: distance to $\rho_0$", fontsize=6)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=6, loc="upper right")
        ax.grid(alpha=0.3)
        lines += [
            f"\n### `{run.name}`\n",
            "| | " + " | ".join(f"{fmt_steps(lo)}–{fmt_steps(hi)}" for lo, hi in zip(edges, edges[1:])) + " |",
            "|---|" + "---|" * bins,
        ]
        for key, label in (
            ("at", "forward starts at ρ_0"),
            ("median", "median distance to ρ_0"),
            ("ok_at", "reached the goal, from ρ_0"),
            ("ok_away", "reached the goal, from elsewhere"),
        ):
            lines.append(f"| {label} | " + " | ".join(cells[key]) + " |")
    fig.tight_layout()
    png = os.path.join(args.figures_dir, f"{args.figure}_starts.png")
    canvas.print_png(png + ".tmp")
    os.replace(png + ".tmp", png)
    print(f"wrote {png}", flush=True)
    return lines


# what a curriculum picture shows of a record, in the order it is drawn (the goals over the targets)
CURRICULUM_STYLE = {
    "target_goals": dict(marker="*", color="tab:green", label=r"$\rho_{tar}$ (target goals)", size=3.0),
    "target_auxiliary_goals": dict(
        marker="+", color="black", label=r"$\phi_a(\rho_{0,tar})$ (target starts)", size=2.5
    ),
    "forward_goals": dict(marker="o", color="red", label="forward goals", size=1.0),
    "auxiliary_goals": dict(marker="o", color="blue", label="auxiliary goals", size=1.0),
}


def draw_curriculum(ax, panel, goals: dict, marker_size: float = 10.0, title: Optional[str] = None) -> list:
    """One panel of the curriculum picture onto a matplotlib Axes: the panel's fixed window,
    axis labels and geometry (an ``envs_reset_free.CurriculumPanel``), then ``goals`` -- a dict
    with curriculum_goals' keys, arrays or a curriculum.jsonl record's lists -- in the panel's goal
    dims.  Goals outside the window are counted in its corner.  Returns the legend's (handle,
    label) pairs of what was drawn."""
    for shape in panel.shapes:
        pts = np.asarray(shape.points, dtype=np.float64).reshape(-1, 2)
        style = dict(color=shape.colour, label=shape.label or None)
        if shape.kind == "polygon" and shape.fill:
            ax.fill(pts[:, 0], pts[:, 1], alpha=0.6, lw=0, zorder=0, **style)
        elif shape.kind in ("polygon", "line"):
            closed = np.concatenate([pts, pts[:1]]) if shape.kind == "polygon" else pts
            ax.plot(closed[:, 0], closed[:, 1], ls=shape.linestyle, lw=1.0, zorder=1, **style)
        elif shape.kind == "point":
            ax.plot(pts[:, 0], pts[:, 1], ls="", marker="s", ms=3.5, zorder=1, **style)
        else:
            raise ValueError(f"unknown shape kind {shape.kind!r}")
    (x0, x1), (y0, y1) = panel.xlim, panel.ylim
    outside = 0
    for key, style in CURRICULUM_STYLE.items():
        dims = panel.forward_dims if key in ("forward_goals", "target_goals") else panel.auxiliary_dims
        if dims is None or goals.get(key) is None:
            continue
        pts = np.asarray(goals[key], dtype=np.float64)[:, list(dims)]
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            s=marker_size * style["size"],
            marker=style["marker"],
            color=style["color"],
            label=style["label"],
            linewidths=0.8 if style["marker"] == "+" else 0.0,
            alpha=0.85,
            zorder=3 if key.startswith("target") else 4,
        )
        if key in ("forward_goals", "auxiliary_goals"):
            outside += int(np.sum((pts[:, 0] < x0) | (pts[:, 0] > x1) | (pts[:, 1] < y0) | (pts[:, 1] > y1)))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(panel.xlabel, fontsize=6, labelpad=1)
    ax.set_ylabel(panel.ylabel, fontsize=6, labelpad=1)
    ax.set_title(panel.title if title is None else title, fontsize=6, pad=2, y=1.0)  # y: no layout search
    ax.locator_params(nbins=5)
    ax.tick_params(labelsize=5, length=2, pad=1)
    if outside:
        ax.text(0.99, 0.01, f"{outside} goals outside", transform=ax.transAxes, ha="right", va="bottom", fontsize=5)
    return list(zip(*ax.get_legend_handles_labels()))


def curriculum_legend(fig, pairs: list, ncol: int, fontsize: float = 5.5):
    """One legend for a figure of curriculum panels: each label once, at the bottom."""
    unique = dict((label, handle) for handle, label in pairs)
    return fig.legend(
        list(unique.values()),
        list(unique),
        loc="lower center",
        ncol=ncol,
        fontsize=fontsize,
        frameon=False,
        handlelength=1.5,
        columnspacing=1.0,
        borderaxespad=0.2,
    )


def curriculum_picture(task, curriculum, size=320, step=None):
    """The curriculum's goals over the task's geometry, one panel per ``task.curriculum_panels``
    (each ``size`` pixels square, side by side), forward goals red, auxiliary goals blue, rho_tar
    and phi_a(rho_0,tar) as targets, a legend, and the step in the title.  Every panel's window
    is fixed by the task table, so pictures of one run compare at a glance.  HWC uint8, ``size``
    pixels high.  Drawn with matplotlib's Agg canvas directly: pyplot's state is left alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = task.curriculum_panels
    if not panels:
        raise ValueError(f"{task.env_id} has no curriculum panels in its task table")
    dpi = 100
    fig = Figure(figsize=(size * len(panels) / dpi, size / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    fig.subplots_adjust(left=0.1 / len(panels), right=1 - 0.03 / len(panels), bottom=0.2, top=0.88, wspace=0.25)
    goals = run_bookkeeping.curriculum_goals(curriculum)
    pairs = []
    for ax, panel in zip(axes, panels):
        pairs += draw_curriculum(ax, panel, goals, marker_size=size / 32)
    curriculum_legend(fig, pairs, ncol=3 * len(panels), fontsize=5 if len(panels) == 1 else 5.5)
    fig.suptitle(task.env_id + ("" if step is None else f", step {int(step):,}"), fontsize=7, y=0.985)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
