"""Ray as the engine of a sweep: worker actors that run tasks, one at a time each.

By default :func:`ray_session` starts a private Ray on this machine (one
worker per core, no dashboard, no metrics, no usage report, every port on
127.0.0.1) and stops it at the end; with an address (``--address`` or
``RAY_ADDRESS``) it joins an existing cluster and sends it the same tasks.

Each worker is an actor whose runner (``make_runner(threads)``, e.g. an
``EpisodeRunner``) is built once in its process, so the object database and
the SURF kernels load once per process. :func:`run_tasks` hands every idle
worker the next task and yields each task as it finishes. A worker that dies
mid-task (killed, out of memory, its node lost) is replaced and the task
retried, up to ``max_attempts``; then the task is yielded with an error and
the sweep goes on. A worker that cannot start ends the sweep
(:class:`EngineError`): it would fail the same way for every task. A worker
is replaced by a fresh process after ``TASKS_PER_WORKER`` tasks, so whatever
a library keeps from one episode to the next cannot grow with the length of
the sweep (pybullet did: docs/decisions.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)

#: Set before Ray is imported, for a private local Ray or a head on 127.0.0.1: no
#: usage report; and Ray's loopback mode (its flag for single-machine Windows/macOS
#: use, which works the same on Linux), so that every server listens on 127.0.0.1
#: only and the driver does not swap 127.0.0.1 for the machine's address.
_LOOPBACK_RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}

#: Seconds to wait for a cluster head's port to answer before giving up (Ray itself retries for minutes).
_CONNECT_TIMEOUT_S = 10.0

#: Object store of a private Ray: results rows and logs are small.
_LOCAL_OBJECT_STORE_BYTES = 128 * 1024**2

#: Seconds between checks for Ctrl-C while waiting for workers.
_WAIT_S = 1.0


class EngineError(RuntimeError):
    """The sweep cannot go on: a worker cannot start, or Ray cannot be reached."""


#: Tasks a worker process runs before it is replaced by a fresh one: a bound on any memory a library keeps
#: between episodes, at the cost of one worker start (a few seconds) per 100 episodes.
TASKS_PER_WORKER = 100


@dataclass(frozen=True)
class Engine:
    """A connected Ray: how many workers to start and how many threads each gets.

    address: the cluster joined, or None for the private local Ray.
    """

    workers: int
    threads: int
    address: str | None


@dataclass(frozen=True)
class Finished:
    """A task done: its runner's outcome, or ``error`` (``error: ...``) when it never produced one."""

    task: Any
    attempts: int
    outcome: Any = None
    error: str | None = None


@contextlib.contextmanager
def ray_session(address: str | None = None, workers: int | None = None) -> Iterator[Engine]:
    """Connect to Ray for the duration of the block; a private local Ray is stopped at the end.

    address: ``HOST:PORT`` of a running cluster's head, or None for
    ``RAY_ADDRESS`` or else a private local Ray. workers: actors to start
    (default: one per core of this machine, or one per CPU of the cluster).
    """
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None or _is_loopback(address):
        for name, value in _LOOPBACK_RAY_ENV.items():
            os.environ.setdefault(name, value)
    if address is not None:
        _check_reachable(address)
    import ray

    quiet = logging.WARNING
    try:
        if address is not None:
            ray.init(address=address, logging_level=quiet, log_to_driver=False)
            n = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            engine = Engine(workers=n, threads=1, address=address)
        else:
            cores = os.cpu_count() or 1
            n = workers or cores
            # "local": a new private Ray even when another one runs on this machine.
            ray.init(address="local", num_cpus=n, include_dashboard=False, dashboard_host="127.0.0.1",
                     logging_level=quiet, log_to_driver=False, object_store_memory=_LOCAL_OBJECT_STORE_BYTES,
                     _system_config={"enable_metrics_collection": False})
            engine = Engine(workers=n, threads=max(1, cores // n), address=None)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        ray.shutdown()
        raise EngineError(f"cannot {'join Ray at ' + address if address else 'start a local Ray'}: {exc}") from exc
    logger.info("Ray %s: %d worker(s), %d thread(s) each", address or "local", engine.workers, engine.threads)
    # Ray's core installs a SIGTERM handler in the driver that aborts it, leaving a private Ray's workers
    # running; a batch scheduler's or kill's SIGTERM should end the sweep like Ctrl-C instead.
    main_thread = threading.current_thread() is threading.main_thread()  # only it may set signal handlers
    previous = signal.signal(signal.SIGTERM, _terminate_as_interrupt) if main_thread else None
    try:
        yield engine
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        ray.shutdown()


def _terminate_as_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of ``HOST:PORT``; None for ``auto`` and other forms Ray accepts."""
    host, _, port = address.rpartition(":")
    return (host.strip("[]"), int(port)) if host and port.isdigit() else None


def _is_loopback(address: str) -> bool:
    hp = _host_port(address)
    return hp is not None and (hp[0] == "localhost" or hp[0].startswith("127.") or hp[0] == "::1")


def _check_reachable(address: str) -> None:
    hp = _host_port(address)
    if hp is None:
        return
    try:
        socket.create_connection(hp, timeout=_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise EngineError(f"cannot reach a Ray head at {address}: {exc}") from None


class _Worker:
    """The actor: one runner per process, one task at a time."""

    def __init__(self, make_runner: Callable[[int], Callable[[Any, int], Any]], threads: int) -> None:
        self._runner = make_runner(threads)

    def ready(self) -> bool:
        return True

    def run(self, task: Any, attempt: int) -> Any:
        return self._runner(task, attempt)


def _short(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run_tasks(tasks: Sequence[Any], make_runner: Callable[[int], Callable[[Any, int], Any]], engine: Engine, *,
              max_attempts: int = 2, tasks_per_worker: int | None = TASKS_PER_WORKER) -> Iterator[Finished]:
    """Run ``tasks`` on ``engine.workers`` actors; yield each as it finishes, in finishing order.

    make_runner(threads) -> runner, runner(task, attempt) -> outcome; both are
    sent to the workers, so they must be picklable (module-level). A runner
    exception is yielded as an error; a dead worker is replaced and its task
    retried until it has had ``max_attempts``. A worker that has run
    ``tasks_per_worker`` tasks (None: no limit) is replaced by a fresh process
    before its next one. Stopping the iteration (Ctrl-C) kills the workers.
    """
    if tasks_per_worker is not None and tasks_per_worker < 1:
        raise ValueError(f"tasks_per_worker: expected >= 1 or None, got {tasks_per_worker}")
    import ray
    from ray.exceptions import RayActorError, RayTaskError

    actor_class = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_Worker)
    n = min(engine.workers, len(tasks))

    def start() -> Any:
        return actor_class.remote(make_runner, engine.threads)

    def check_started(exc: RayActorError) -> None:
        if exc.actor_init_failed:
            raise EngineError(f"a worker cannot start: {_short(str(exc), 2000)}") from None

    actors = [start() for _ in range(n)]
    try:
        try:
            ray.get([actor.ready.remote() for actor in actors])
        except RayActorError as exc:
            check_started(exc)
            raise EngineError(f"a worker died while starting: {_short(str(exc))}") from None
        queue = deque((task, 1) for task in tasks)
        running: dict[Any, tuple[int, Any, int]] = {}
        ran = [0] * n  # tasks run by each worker process

        def replace(i: int) -> None:
            with contextlib.suppress(Exception):
                ray.kill(actors[i])
            actors[i] = start()
            ran[i] = 0

        def submit(i: int) -> None:
            if queue:
                if tasks_per_worker is not None and ran[i] >= tasks_per_worker:
                    replace(i)
                task, attempt = queue.popleft()
                running[actors[i].run.remote(task, attempt)] = (i, task, attempt)
                ran[i] += 1

        for i in range(n):
            submit(i)
        while running:
            ready, _ = ray.wait(list(running), num_returns=1, timeout=_WAIT_S)
            for ref in ready:
                i, task, attempt = running.pop(ref)
                finished: Finished | None = None
                try:
                    finished = Finished(task, attempt, outcome=ray.get(ref))
                except RayTaskError as exc:
                    cause = exc.cause
                    finished = Finished(task, attempt, error=f"error: {type(cause).__name__}: {_short(str(cause))}")
                except RayActorError as exc:
                    check_started(exc)
                    replace(i)
                    if attempt < max_attempts:
                        logger.warning("worker died running %s (attempt %d); retrying: %s", task, attempt,
                                       _short(str(exc)))
                        queue.appendleft((task, attempt + 1))
                    else:
                        finished = Finished(task, attempt,
                                            error=f"error: worker died {attempt} times: {_short(str(exc))}")
                if finished is not None:
                    yield finished
                submit(i)
    finally:
        for actor in actors:
            with contextlib.suppress(Exception):
                ray.kill(actor)
