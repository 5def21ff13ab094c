"""A sweep's summary: ``DIR/summary.md`` and the plots, from ``DIR/results.sqlite`` alone.

Per planner: episodes, success rate with its 95 % Wilson interval, steps and
removals as median [q1, q3] (as STAX-RAY reports them), mean pushes and
clears, errors; success per object count; the failed episodes by cause
(:mod:`clutter_search.evaluation.failures`, from their logs). In target mode also the time (by
the arm's clock) and the actions to find the target, relative to
``optimal`` on the same scenes. Episodes that ended in ``error: ...`` count
as failures in the success rate and are left out of the effort figures.
"""

from __future__ import annotations

import logging
import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutter_search.atomic_io import atomic_write
from clutter_search.evaluation.failures import failure_lines
from clutter_search.evaluation.plan import EvaluationConfig
from clutter_search.evaluation.stats import median_quartiles, wilson_interval
from clutter_search.evaluation.store import RESULTS_NAME, RUNS_NAME, ResultsStore

logger = logging.getLogger(__name__)

SUMMARY_NAME = "summary.md"
#: The planner target-mode costs are relative to.
REFERENCE_PLANNER = "optimal"

Row = Mapping[str, Any]


def is_error(row: Row) -> bool:
    return str(row["reason"]).startswith("error:")


@dataclass(frozen=True)
class RelativeCost:
    """Target mode, one planner against the reference on the scenes both found the target in.

    pairs: such scenes. time_s, actions: the planner's means there; ratios:
    its means over the reference's (None when the reference's is 0).
    """

    pairs: int
    time_s: float
    actions: float
    time_ratio: float | None
    actions_ratio: float | None


def planners_of(rows: Sequence[Row]) -> list[str]:
    return sorted({str(r["planner"]) for r in rows})


def success_by_objects(rows: Sequence[Row], planner: str) -> dict[int, tuple[int, int]]:
    """Object count -> (successes, episodes) of one planner."""
    counts: dict[int, list[int]] = defaultdict(lambda: [0, 0])
    for r in rows:
        if r["planner"] == planner:
            counts[int(r["objects"])][0] += int(r["success"])
            counts[int(r["objects"])][1] += 1
    return {n: (s, t) for n, (s, t) in sorted(counts.items())}


def relative_costs(rows: Sequence[Row]) -> dict[str, RelativeCost]:
    """Each planner's RelativeCost against REFERENCE_PLANNER; empty without reference rows."""
    by_key = {(r["seed"], r["planner"]): r for r in rows if r["success"] and not is_error(r)}
    reference = {seed: r for (seed, planner), r in by_key.items() if planner == REFERENCE_PLANNER}
    if not reference:
        return {}
    costs = {}
    for planner in planners_of(rows):
        pairs = [(by_key[(seed, planner)], ref) for seed, ref in reference.items() if (seed, planner) in by_key]
        if not pairs:
            continue
        mean = {k: sum(float(p[k] or 0.0) for p, _ in pairs) / len(pairs) for k in ("action_time_s", "steps")}
        ref = {k: sum(float(q[k] or 0.0) for _, q in pairs) / len(pairs) for k in ("action_time_s", "steps")}
        costs[planner] = RelativeCost(
            pairs=len(pairs), time_s=mean["action_time_s"], actions=mean["steps"],
            time_ratio=mean["action_time_s"] / ref["action_time_s"] if ref["action_time_s"] > 0 else None,
            actions_ratio=mean["steps"] / ref["steps"] if ref["steps"] > 0 else None)
    return costs


def _mq(values: Sequence[float]) -> str:
    mq = median_quartiles(values)
    return "-" if mq is None else f"{mq[0]:g} [{mq[1]:g}, {mq[2]:g}]"


def _mean(values: Sequence[float]) -> str:
    return "-" if not values else f"{sum(values) / len(values):.2f}"


def _ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def summary_markdown(rows: Sequence[Row], config: EvaluationConfig, results: Path) -> str:
    """The text of summary.md."""
    seeds = sorted({int(r["seed"]) for r in rows})
    versions = sorted({str(r["code_version"]) for r in rows})
    lines = [
        f"# Evaluation: {results.parent.name}",
        "",
        f"- configuration: {config.describe()}",
        f"- object database: `{config.db_digest}`",
        f"- {len(rows)} episodes on {len(seeds)} scenes (seeds {seeds[0]}-{seeds[-1]}), "
        f"{sum(is_error(r) for r in rows)} ended in an error",
        f"- code version(s): {', '.join(versions)}",
        f"- rows: `{results.name}` (table `episodes`); episode logs: `runs/<run_id>/episode.jsonl`",
        "",
        "| planner | episodes | success | 95% CI | steps median [q1, q3] | removals median [q1, q3] "
        "| pushes (mean) | clears (mean) | errors | wall s (median) |",
        "|---|---:|---:|---|---|---|---:|---:|---:|---:|",
    ]
    for planner in planners_of(rows):
        mine = [r for r in rows if r["planner"] == planner]
        ran = [r for r in mine if not is_error(r)]
        wins = sum(int(r["success"]) for r in mine)
        lo, hi = wilson_interval(wins, len(mine))
        wall = median_quartiles([float(r["wall_s"]) for r in ran if r["wall_s"] is not None])
        lines.append(
            f"| {planner} | {len(mine)} | {100.0 * wins / len(mine):.1f}% | [{100 * lo:.1f}, {100 * hi:.1f}]% "
            f"| {_mq([r['steps'] for r in ran])} | {_mq([r['removals'] for r in ran])} "
            f"| {_mean([r['pushes'] for r in ran])} | {_mean([r['clears'] for r in ran])} "
            f"| {len(mine) - len(ran)} | {'-' if wall is None else f'{wall[0]:.0f}'} |")
    counts = sorted({int(r["objects"]) for r in rows})
    lines += ["", "Success per object count (successes/episodes):", "",
              "| planner | " + " | ".join(str(n) for n in counts) + " |",
              "|---|" + "---:|" * len(counts)]
    for planner in planners_of(rows):
        by_n = success_by_objects(rows, planner)
        lines.append(f"| {planner} | " + " | ".join(
            f"{by_n[n][0]}/{by_n[n][1]}" if n in by_n else "-" for n in counts) + " |")
    failures = failure_lines(rows, results.parent / RUNS_NAME)
    if failures:
        lines += ["", *failures]
    if config.target_mode:
        lines += ["", *_target_section(rows)]
    return "\n".join(lines) + "\n"


def _target_section(rows: Sequence[Row]) -> list[str]:
    costs = relative_costs(rows)
    if not costs:
        return [f"Target mode: no successful `{REFERENCE_PLANNER}` episodes to compare with."]
    lines = [
        f"Target mode: time (arm's clock) and actions to find the target, relative to `{REFERENCE_PLANNER}` "
        "on the scenes where both found it:",
        "",
        "| planner | scenes | time s (mean) | actions (mean) | time / optimal | actions / optimal |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for planner, c in costs.items():
        lines.append(f"| {planner} | {c.pairs} | {c.time_s:.1f} | {c.actions:.2f} | {_ratio(c.time_ratio)} "
                     f"| {_ratio(c.actions_ratio)} |")
    return lines


def write_report(out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write ``out_dir/summary.md`` and the PNG plots from ``out_dir/results.sqlite``; returns their paths.

    Raises ResultsError when there is no readable results file or it has no rows.
    """
    from clutter_search.evaluation.plots import write_plots
    from clutter_search.evaluation.store import ResultsError

    out_dir = Path(out_dir)
    results = out_dir / RESULTS_NAME
    with ResultsStore.open_existing(results) as store:
        rows, config = store.rows(), EvaluationConfig(**store.config)
    if not rows:
        raise ResultsError(f"{results}: no episodes yet")
    summary = atomic_write(out_dir / SUMMARY_NAME, summary_markdown(rows, config, results))
    return [summary, *write_plots(rows, out_dir, target_mode=config.target_mode)]
