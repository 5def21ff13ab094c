"""The PNG plots of a sweep (matplotlib, headless Agg backend).

- ``success_by_objects.png``: success rate per planner against the object
  count, with 95 % Wilson intervals;
- ``steps_removals.png``: steps and removals per planner as box plots
  (median, quartiles, whiskers at 1.5 IQR), errors left out;
- ``target_cost.png`` (target mode): time and actions to find the target
  relative to ``optimal``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from clutter_search.plotting import pyplot, save_figure
from clutter_search.evaluation.report import REFERENCE_PLANNER, is_error, planners_of, relative_costs, \
    success_by_objects
from clutter_search.evaluation.stats import wilson_interval

logger = logging.getLogger(__name__)

Row = Mapping[str, Any]


def _save(fig: Any, path: Path) -> Path:
    return save_figure(fig, path, dpi=120)


def plot_success(rows: Sequence[Row], path: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    planners = planners_of(rows)
    width = 0.6 / max(1, len(planners))
    for k, planner in enumerate(planners):
        by_n = success_by_objects(rows, planner)
        xs = [n + (k - (len(planners) - 1) / 2) * width for n in by_n]
        rates = [s / t for s, t in by_n.values()]
        intervals = [wilson_interval(s, t) for s, t in by_n.values()]
        lower = [r - lo for r, (lo, _) in zip(rates, intervals)]
        upper = [hi - r for r, (_, hi) in zip(rates, intervals)]
        ax.errorbar(xs, rates, yerr=[lower, upper], marker="o", capsize=3, label=planner)
    ax.set_xlabel("objects in the scene")
    ax.set_ylabel("success rate (95% Wilson interval)")
    ax.set_ylim(-0.02, 1.02)
    counts = sorted({int(r["objects"]) for r in rows})
    ax.set_xticks(counts)
    ax.set_xlim(counts[0] - 0.5, counts[-1] + 0.5)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_effort(rows: Sequence[Row], path: Path) -> Path:
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    planners = planners_of(rows)
    fig, axes = plt.subplots(1, 2, figsize=(8, 4), layout="constrained")
    for ax, column in zip(axes, ("steps", "removals")):
        data = [[r[column] for r in rows if r["planner"] == p and not is_error(r)] for p in planners]
        ax.boxplot(data, tick_labels=planners, showmeans=False)
        ax.set_title(f"{column} per episode")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_target_cost(rows: Sequence[Row], path: Path) -> Path | None:
    costs = relative_costs(rows)
    if not costs:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    planners = list(costs)
    xs = range(len(planners))
    ax.bar([x - 0.2 for x in xs], [costs[p].time_ratio or 0.0 for p in planners], 0.4, label="time")
    ax.bar([x + 0.2 for x in xs], [costs[p].actions_ratio or 0.0 for p in planners], 0.4, label="actions")
    ax.axhline(1.0, color="grey", linewidth=1)
    ax.set_xticks(list(xs), planners)
    ax.set_ylabel(f"mean relative to {REFERENCE_PLANNER}")
    ax.set_title("target mode: cost to find the target")
    ax.legend()
    return _save(fig, path)


def write_plots(rows: Sequence[Row], out_dir: Path, *, target_mode: bool) -> list[Path]:
    """Write the plots into ``out_dir``; returns the paths written."""
    paths = [plot_success(rows, out_dir / "success_by_objects.png"), plot_effort(rows, out_dir / "steps_removals.png")]
    if target_mode:
        target = plot_target_cost(rows, out_dir / "target_cost.png")
        if target is not None:
            paths.append(target)
    return paths
