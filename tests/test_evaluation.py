"""``clutter-search evaluate``: statistics, the results store, sweeps through local Ray and a ``ray start`` head."""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import shutil
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clutter_search.cli import main
from conftest import default_sigint
from clutter_search.episode_log import read_episode
from clutter_search.evaluation.episode import EpisodeOutcome, base_row, end_reason
from clutter_search.evaluation.plan import EpisodeTask, EvaluationConfig, object_count, plan_sweep, draw_target
from clutter_search.evaluation.report import write_report
from clutter_search.evaluation.stats import median_quartiles, wilson_interval
from clutter_search.evaluation.store import COLUMN_NAMES, COLUMNS, ResultsError, ResultsStore
from clutter_search.evaluation.sweep import run_sweep

#: The smallest real episodes: teleport, half resolution, one frame, few steps.
TINY = ["--objects", "4", "--teleport", "--resolution", "half", "--frames", "1", "--max-steps", "3"]
CONFIG = EvaluationConfig(objects_min=4, objects_max=4, teleport=True, frames=1, resolution="half", db_digest="x")


# -- statistics -------------------------------------------------------------------


@pytest.mark.parametrize("successes, n, lo, hi", [
    (8, 10, 0.4902, 0.9433), (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (50, 100, 0.4038, 0.5962),
    (87, 100, 0.7902, 0.9224), (0, 0, 0.0, 1.0),
])
def test_wilson_interval_known_values(successes, n, lo, hi):
    assert wilson_interval(successes, n) == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_interval_always_holds_the_rate():
    # 1 of 1 ... 300 of 300: rounding once put the upper end a hair below 100 % (a negative error bar)
    for n in range(1, 400):
        for successes in range(n + 1):
            lo, hi = wilson_interval(successes, n)
            assert 0.0 <= lo <= successes / n <= hi <= 1.0, (successes, n)


def test_wilson_interval_rejects_impossible_counts():
    with pytest.raises(ValueError, match="successes <= n"):
        wilson_interval(3, 2)


def test_median_quartiles():
    assert median_quartiles([1, 2, 3, 4, 5]) == (3.0, 2.0, 4.0)
    assert median_quartiles([]) is None


# -- planning ---------------------------------------------------------------------


def test_plan_is_seeded_and_extending_keeps_the_scenes_run():
    config = EvaluationConfig(objects_min=4, objects_max=7)
    small = plan_sweep(config, scenes=3, first_seed=10, planners=("utility", "optimal"), check_fit=False)
    large = plan_sweep(config, scenes=5, first_seed=10, planners=("utility", "optimal"), check_fit=False)
    assert large.tasks[:6] == small.tasks
    assert len({t.run_id for t in large.tasks}) == 10
    assert all(4 <= t.n_objects <= 7 and t.n_objects == object_count(t.seed, 4, 7) for t in large.tasks)
    assert {t.n_objects for t in plan_sweep(config, scenes=40, first_seed=0, planners=("optimal",),
                                             check_fit=False).tasks} == {4, 5, 6, 7}


def test_draw_target_is_a_known_type_of_the_scene_and_seeded():
    from clutter_search.sim import random_scene

    known = ("cereal_box", "milk_carton", "soda_can", "tea_box")
    for seed in range(5):
        scene = random_scene(seed, 5)
        target = draw_target(scene, seed, known)
        assert target in known and target in {pl.type_name for pl in scene.placements}
        assert draw_target(scene, seed, known) == target
    with pytest.raises(ValueError, match="no object type the database knows"):
        draw_target(random_scene(0, 4), 0, ("nothing",))


def test_hidden_target_is_drawn_among_the_types_nobody_sees():
    from clutter_search.evaluation.episode import start_visibility
    from clutter_search.sim import random_scene

    scene = random_scene(3, 6)
    known = tuple(sorted({pl.type_name for pl in scene.placements}))
    visible = start_visibility(scene, "half")
    assert set(visible) == set(known) and all(0.0 <= v <= 1.0 for v in visible.values())
    assert visible[draw_target(scene, 3, known, visible)] < 0.05 or min(visible.values()) >= 0.05
    shown = dict.fromkeys(known, 0.5) | {known[-1]: 0.2}
    assert draw_target(scene, 3, known, shown) == known[-1]  # every type shows: the least visible one


# -- results store ----------------------------------------------------------------


def _row(seed: int, planner: str, config: EvaluationConfig = CONFIG, **values) -> dict:
    task = EpisodeTask(seed, 4, planner)
    row = base_row(task, config.digest(), target=values.pop("target", None), reason="done", attempts=1)
    row.update(success=1, steps=3, removals=2, pushes=1, clears=0, action_time_s=28.0, wall_s=5.0)
    row.update(values)
    return row


def test_store_resumes_with_the_finished_rows(tmp_path):
    path = tmp_path / "results.sqlite"
    with ResultsStore.create_or_check(path, CONFIG.as_dict(), CONFIG.digest()) as store:
        store.add(_row(0, "optimal"))
        store.add(_row(1, "utility", success=0, reason="step limit"))
    with ResultsStore.create_or_check(path, CONFIG.as_dict(), CONFIG.digest()) as store:
        assert store.finished() == {(0, "optimal"), (1, "utility")}
        assert [r["reason"] for r in store.rows()] == ["done", "step limit"]
    # Read without this project's code.
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT count(*), sum(success) FROM episodes").fetchone() == (2, 1)


def test_store_refuses_another_configuration_and_leaves_it(tmp_path):
    path = tmp_path / "results.sqlite"
    ResultsStore.create_or_check(path, CONFIG.as_dict(), CONFIG.digest()).close()
    before = path.read_bytes()
    other = EvaluationConfig(objects_min=4, objects_max=4, teleport=True, frames=3, resolution="half", db_digest="x")
    with pytest.raises(ResultsError, match="written by another configuration") as info:
        ResultsStore.create_or_check(path, other.as_dict(), other.digest())
    assert str(path) in str(info.value) and "frames: 1 there, 3 here" in str(info.value)
    assert path.read_bytes() == before


def test_store_refuses_a_newer_schema_and_a_foreign_file(tmp_path):
    path = tmp_path / "results.sqlite"
    ResultsStore.create_or_check(path, CONFIG.as_dict(), CONFIG.digest()).close()
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    with pytest.raises(ResultsError, match="schema version 2 is newer") as info:
        ResultsStore.create_or_check(path, CONFIG.as_dict(), CONFIG.digest())
    assert str(path) in str(info.value)
    foreign = tmp_path / "notes.sqlite"
    foreign.write_text("not a database")
    with pytest.raises(ResultsError, match="not a clutter-search results file"):
        ResultsStore.open_existing(foreign)


def test_docs_list_every_column():
    text = (Path(__file__).parents[1] / "docs" / "evaluation.md").read_text(encoding="utf-8")
    missing = [c.name for c in COLUMNS if f"`{c.name}`" not in text]
    assert not missing, f"docs/evaluation.md does not describe {missing}"


# -- report -----------------------------------------------------------------------


def test_report_writes_summary_and_plots_with_target_costs(tmp_path):
    config = EvaluationConfig(objects_min=4, objects_max=4, target_draw="random", db_digest="x")
    with ResultsStore.create_or_check(tmp_path / "results.sqlite", config.as_dict(), config.digest()) as store:
        for seed in range(3):
            store.add(_row(seed, "optimal", config, target="tea_box", action_time_s=20.0, steps=2))
            store.add(_row(seed, "closest-first", config, target="tea_box", action_time_s=30.0, steps=3))
        store.add(_row(3, "optimal", config, success=0, reason="error: worker died 2 times: killed", steps=None))
    paths = write_report(tmp_path)
    assert {p.name for p in paths} == {"summary.md", "success_by_objects.png", "steps_removals.png",
                                       "target_cost.png"}
    assert all(p.stat().st_size > 0 for p in paths)
    text = (tmp_path / "summary.md").read_text()
    assert "| optimal | 4 | 75.0% | [30.1, 95.4]% | 2 [2, 2] |" in text
    assert "| closest-first | 3 | 30.0 | 3.00 | 1.500 | 1.500 |" in text


def test_report_of_a_folder_without_results_fails_cleanly(tmp_path, capsys):
    assert main(["evaluate", "--report", str(tmp_path)]) == 2
    assert "no results file here" in capsys.readouterr().err


# -- command line -----------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--planners", "closest-first,greedy"], "unknown planner 'greedy'; valid: closest-first, optimal, utility"),
    (["--target", "beer"], "unknown target 'beer'; valid: "),
    (["--resolution", "quarter"], "unknown resolution 'quarter'; valid: full, half"),
    (["--target-mode", "any"], "unknown target mode 'any'; valid: random, hidden"),
])
def test_bad_options_list_the_valid_ones(argv, message, tmp_path, capsys):
    assert main(["evaluate", "--scenes", "1", "--out", str(tmp_path / "out"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_sweep_needs_scenes_and_out(tmp_path, capsys):
    assert main(["evaluate", "--scenes", "2"]) == 2
    assert "needs --scenes N and --out DIR" in capsys.readouterr().err


def test_an_address_without_a_ray_head_fails_cleanly(tmp_path, capsys):
    address = f"127.0.0.1:{_free_port()}"
    assert main(["evaluate", "--scenes", "1", *TINY, "--address", address, "--out", str(tmp_path)]) == 2
    assert f"cannot reach a Ray head at {address}" in capsys.readouterr().err


def test_bad_object_range(capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", "--scenes", "1", "--objects", "9-4", "--out", "x"])
    assert "need 1 <= MIN <= MAX objects, got '9-4'" in capsys.readouterr().err


# -- sweeps through Ray -----------------------------------------------------------


def _rows(out: Path) -> list[dict]:
    with ResultsStore.open_existing(out / "results.sqlite") as store:
        return store.rows()


def _check_rows_against_logs(out: Path, rows: list[dict]) -> None:
    for row in rows:
        episode = read_episode(out / "runs" / row["run_id"])
        end = episode.end
        assert episode.start["seed"] == row["seed"] and episode.start["planner"] == row["planner"]
        assert episode.start["scene"]["name"] == row["scene"]
        assert len(episode.start["scene"]["placements"]) == row["objects"]
        assert row["success"] == int(end["success"]) and row["reason"] == end_reason(end)
        for name in ("steps", "removals", "pushes", "clears", "contact_free_removals"):
            assert row[name] == end[name], name
        assert row["found"] == len(end["truth_found"])
        assert row["known"] == len(end["truth_found"]) + len(end["truth_missed"])
        for column, key in (("arm_s", "act_s"), ("perception_s", "perceive_s"), ("render_s", "capture_s")):
            assert row[column] == pytest.approx(sum(s["timings_s"][key] for s in episode.steps))
        assert row["db_digest"] == episode.start["object_db_digest"]


def test_tiny_sweep_on_local_ray_then_rerun_adds_nothing(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["evaluate", "--scenes", "2", "--planners", "closest-first,optimal", *TINY, "--workers", "2",
            "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "[4/4]" in err and "episodes/h" in err and "ETA" in err
    rows = _rows(out)
    assert sorted((r["seed"], r["planner"]) for r in rows) == [
        (0, "closest-first"), (0, "optimal"), (1, "closest-first"), (1, "optimal")]
    assert all(r["attempts"] == 1 and not r["reason"].startswith("error") for r in rows)
    assert len({r["worker"] for r in rows}) <= 2
    _check_rows_against_logs(out, rows)
    assert {"summary.md", "success_by_objects.png", "steps_removals.png"} <= {p.name for p in out.iterdir()}

    assert main(argv) == 0
    assert "0 episode(s) run, 4 already in" in capsys.readouterr().err
    assert _rows(out) == rows


class _FakeRunner:
    """Stands in for EpisodeRunner: scene 1 kills its worker once, scene 2 every time, scene 3 raises."""

    def __init__(self, config_digest: str, threads: int) -> None:
        self.config_digest = config_digest

    def __call__(self, task, attempt):
        if task.seed == 2 or (task.seed == 1 and attempt == 1):
            os._exit(1)
        if task.seed == 3:
            raise ValueError("a broken scene")
        row = base_row(task, self.config_digest, target=None, reason="done", attempts=attempt)
        row.update(success=1, steps=1, removals=1, wall_s=0.1)
        return EpisodeOutcome(row, None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """A real Ray head on 127.0.0.1 started with ``ray start --block``; its process group is ended afterwards.

    (``ray stop`` would end every Ray on the machine; ending the group we started ends only ours.)
    """
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    assert ray is not None, "the ray command is not installed"
    # As engine.ray_session does for a loopback address, before anything here imports ray.
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    port = _free_port()
    log = tmp_path_factory.mktemp("ray-head") / "head.log"
    ports = {"--dashboard-agent-listen-port": _free_port(),
             "--dashboard-agent-grpc-port": _free_port(), "--metrics-export-port": _free_port()}
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    with open(log, "w") as fh:
        head = subprocess.Popen(
            [ray, "start", "--head", "--block", "--node-ip-address=127.0.0.1", f"--port={port}",
             "--include-dashboard=false", "--disable-usage-stats", "--num-cpus=2",
             *(f"{k}={v}" for k, v in ports.items())],
            stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in log.read_text():
            assert head.poll() is None, f"ray start failed:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"ray start took over 120 s:\n{log.read_text()}"
            time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        head.terminate()  # ray start --block then stops the processes it started
        try:
            head.wait(timeout=90)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(head.pid, signal.SIGKILL)  # whatever of that group is left


def test_sweep_through_a_ray_start_head(ray_head, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["evaluate", "--scenes", "1", "--planners", "optimal", *TINY, "--address", ray_head,
                 "--out", str(out)]) == 0
    rows = _rows(out)
    assert [(r["seed"], r["planner"]) for r in rows] == [(0, "optimal")]
    assert not rows[0]["reason"].startswith("error")
    _check_rows_against_logs(out, rows)


def test_dead_workers_are_retried_once_and_errors_become_rows(ray_head, tmp_path):
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    sweep = plan_sweep(CONFIG, scenes=5, first_seed=0, planners=("optimal",), check_fit=False)
    result = run_sweep(sweep, tmp_path, address=ray_head, workers=2,
                       make_runner=functools.partial(_FakeRunner, CONFIG.digest()))
    assert (result.ran, result.skipped) == (5, 0)
    rows = {r["seed"]: r for r in _rows(tmp_path)}
    assert [rows[s]["reason"] for s in (0, 1, 4)] == ["done"] * 3
    assert [rows[s]["attempts"] for s in range(5)] == [1, 2, 2, 1, 1]
    assert rows[2]["reason"].startswith("error: worker died 2 times") and rows[2]["success"] == 0
    assert rows[3]["reason"] == "error: ValueError: a broken scene"
    assert set(rows[2]) == set(COLUMN_NAMES)


def _process_table() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state letter) of every process now."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        table[int(stat.parent.name)] = (int(fields[1]), fields[0])
    return table


def _descendants(pid: int) -> set[int]:
    """The processes started by pid and by its children (a sweep's Ray head, raylet and workers)."""
    table = _process_table()
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, (parent, _) in table.items() if parent in frontier} - found
        found |= frontier
    return found


def _alive(pids: set[int]) -> set[int]:
    table = _process_table()
    return {p for p in pids if p in table and table[p][1] != "Z"}


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_sweep_keeps_its_rows_and_leaves_no_ray_behind(sig, tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "clutter_search.cli", "evaluate", "--scenes", "6", "--planners", "closest-first",
           *TINY, "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=default_sigint)
    try:
        lines = []
        for line in proc.stderr:  # the first finished episode, then the signal
            lines.append(line)
            if line.startswith("[1/6]"):
                break
        assert lines and lines[-1].startswith("[1/6]"), "".join(lines)
        started = _descendants(proc.pid)
        assert started, "the sweep runs its episodes in Ray worker processes"
        proc.send_signal(sig)
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == 130, rest
        assert "interrupted; every finished episode is kept" in rest
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    kept = _rows(out)
    reported = [line for line in (*lines, *rest.splitlines()) if line.startswith("[")]
    # every episode reported finished has its row, none more; and the signal ended the sweep early
    assert len(kept) == len(reported) and len(kept) < 6, (len(kept), reported)
    _check_rows_against_logs(out, kept)
    deadline = time.monotonic() + 30
    while _alive(started) and time.monotonic() < deadline:  # Ray's processes end with the driver
        time.sleep(0.5)
    left = _alive(started)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"left running after the sweep ended: {left}"


class _PidRunner:
    """A runner that says which process ran each task."""

    def __init__(self, threads: int) -> None:
        pass

    def __call__(self, task, attempt):
        return os.getpid()


def test_a_worker_is_replaced_by_a_fresh_process_after_its_share_of_tasks(ray_head):
    from ray import cloudpickle

    from clutter_search.evaluation.engine import ray_session, run_tasks

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    with ray_session(ray_head, workers=1) as engine:
        done = list(run_tasks(list(range(5)), _PidRunner, engine, tasks_per_worker=2))
    pids = [d.outcome for d in sorted(done, key=lambda d: d.task)]
    assert all(d.error is None and d.attempts == 1 for d in done)
    # one worker at a time: tasks 0-1 in one process, 2-3 in the next, 4 in a third
    assert pids[0] == pids[1] != pids[2] == pids[3] != pids[4] and len(set(pids)) == 3
    with pytest.raises(ValueError, match="tasks_per_worker"):
        next(run_tasks([0], _PidRunner, engine, tasks_per_worker=0))


def test_config_of_hard_scenes_and_its_resume_check(tmp_path):
    """--unknown / --textureless / --difficulty reach the sweep's configuration and its tasks' scenes; a
    results file of other values is refused; a configuration without them keeps the digest it had."""
    import argparse

    from clutter_search.cli import evaluate
    from clutter_search.sim import DISTRACTOR_TYPES, TEXTURELESS_TYPES

    assert CONFIG.digest() == "7f39815a0d8ccdda"  # as before the fields existed (main 3c77090)
    parser = argparse.ArgumentParser()
    evaluate.register(parser.add_subparsers())
    args = parser.parse_args(["evaluate", "--scenes", "2", "--first-seed", "3", "--difficulty", "hard",
                              "--out", str(tmp_path)])
    sweep = evaluate._plan(args)
    config = sweep.config
    assert (config.objects_min, config.objects_max, config.unknown, config.textureless) == (8, 14, 2, 2)
    task = sweep.tasks[0]
    assert task.run_id.startswith(f"random-3-{task.n_objects}-u2-t2-")
    names = [p.type_name for p in task.scene().placements]
    assert task.scene().name == task.scene_name and len(names) == task.n_objects
    assert sum(n in DISTRACTOR_TYPES for n in names) == 2 and sum(n in TEXTURELESS_TYPES for n in names) == 2
    args = parser.parse_args(["evaluate", "--scenes", "2", "--objects", "6", "--unknown", "1", "--out", "x"])
    assert (lambda c: (c.objects_min, c.unknown, c.textureless))(evaluate._plan(args).config) == (6, 1, 0)
    path = tmp_path / "results.sqlite"
    ResultsStore.create_or_check(path, config.as_dict(), config.digest()).close()
    other = EvaluationConfig(**{**config.as_dict(), "unknown": 1})
    with pytest.raises(ResultsError, match="unknown: 2 there, 1 here"):
        ResultsStore.create_or_check(path, other.as_dict(), other.digest())
    with pytest.raises(ValueError, match="do not fit among the 3"):
        EvaluationConfig(objects_min=3, objects_max=5, unknown=2, textureless=2)


def test_evaluate_refuses_more_unknown_objects_than_the_set_has(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["evaluate", "--scenes", "1", "--objects", "10-12", "--unknown", "8", "--out", str(out)]) == 2
    assert "unknown=8: the object set has 6" in capsys.readouterr().err


def test_the_fit_check_tries_the_next_seeds_only_for_a_full_shelf(monkeypatch):
    import clutter_search.sim as sim
    from clutter_search.sim.scenes import ShelfFullError

    tried = []

    def fake_scene(seed, n, **kwargs):
        tried.append(seed)
        if seed < 11:  # 5, 6, 7 and 10 do not fit
            raise ShelfFullError(f"cannot fit {n} objects (seed {seed})")

    monkeypatch.setattr(sim, "random_scene", fake_scene)
    config = EvaluationConfig(objects_min=8, objects_max=14, unknown=2, textureless=2)
    assert len(plan_sweep(config, scenes=2, first_seed=10, planners=("optimal",)).tasks) == 2
    assert tried == [10, 11]
    tried.clear()
    with pytest.raises(ShelfFullError, match="seed 7"):
        plan_sweep(config, scenes=2, first_seed=5, planners=("optimal",))
    assert tried == [5, 6, 7]
