"""Evaluation at scale: sweeps of simulated episodes on Ray, their results, summary and plots.

Data flow of ``clutter-search evaluate``:

    plan.plan_sweep -> Sweep (EvaluationConfig, one EpisodeTask per scene x planner)
    sweep.run_sweep -> skips the (seed, planner) rows store.ResultsStore already has,
        engine.run_tasks -> Ray actors, each an episode.EpisodeRunner (DB and recogniser loaded once)
            -> the wiring function per task -> EpisodeOutcome (row + episode.jsonl bytes)
        -> DIR/runs/<run id>/episode.jsonl, then one row in DIR/results.sqlite
    report.write_report -> DIR/summary.md, plots.write_plots -> DIR/*.png

See docs/evaluation.md for the commands, the results schema and Ray clusters.
"""
