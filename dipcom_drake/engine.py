"""Where episodes run: the local engine (this process, or spawned worker processes on this
machine) or the Ray engine (one Ray task per episode, on a Ray cluster).

    from dipcom_drake.engine import EngineOptions, run_jobs

    for index, result in run_jobs(run_rollout, jobs, EngineOptions(engine="ray"),
                                  describe=lambda job: f"rollout seed {job.seed}", say=print):
        ...

``run_jobs(fn, jobs, options)`` calls ``fn(job)`` once per job and yields ``(index, result)``
as the jobs finish, in any order (``in_job_order`` puts them back in order). Each call builds
its own diagram, so a job's result depends only on the job (its seed), not on the engine, the
worker or the order: `evaluate` and `collect` write the same numbers and episodes with either
engine.

A job that fails (an exception, a killed worker process, a lost Ray node) is reported through
`say` with `describe(job)` (which names its seed) and run again once; a second failure raises
:class:`EngineError` naming the job. Results already yielded are kept by the caller (collect
has committed them to its file).

Engines:

* ``local``: ``workers`` 1 runs the jobs here, one after another; more runs them in that many
  spawned processes (each with one torch thread; they die with this process); a worker that
  dies is replaced and its job runs again.
* ``ray``: each job is one Ray task of 1 CPU (one torch thread), at most twice the cluster's
  CPUs in flight. ``ray_address`` None starts or joins a local Ray instance (``ray.init()``);
  an address ("HOST:PORT" of a head started with ``ray start --head``) joins that cluster.
  Ray is an optional extra (``pip install -e ".[ray]"``). Every node needs the same
  dipcom_drake installed, and the checkpoints the jobs read at the same paths (a shared file
  system or the same install); what the jobs return travels back through Ray, so outputs are
  written here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import traceback
from typing import Any, Callable, Iterable, Iterator, Sequence

ENGINES = ("local", "ray")


class EngineError(RuntimeError):
    """The engine cannot start, or a job failed on its retry too."""


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not Linux)
        return os.cpu_count() or 1


@dataclasses.dataclass(frozen=True)
class EngineOptions:
    engine: str = "local"  # "local" or "ray"
    workers: int = 1  # local: worker processes (1: run in this process); ray: unused
    ray_address: str | None = None  # ray: HOST:PORT of a running cluster (None: ray.init())
    retries: int = 1  # times a failed job runs again before EngineError

    def __post_init__(self):
        if self.engine not in ENGINES:
            raise EngineError(f"unknown engine {self.engine!r}; engines: {', '.join(ENGINES)}")
        if self.workers < 1 or self.retries < 0:
            raise EngineError("workers must be >= 1 and retries >= 0")
        if self.ray_address is not None and self.engine != "ray":
            raise EngineError("a Ray address needs the ray engine (--engine ray)")


def frame_render_mode_for(options: EngineOptions) -> str:
    """The ``render`` of the episodes `options` runs (``rollout.frame_render_mode``): "auto"
    (each recording's frames in a second process) where the local engine leaves a core for
    every episode's renderer, "inline" where its ``workers`` episodes already fill the cores
    (``2 x workers > usable_cores()``) and for Ray tasks (a task reserves one CPU)."""
    if options.engine != "local":
        return "inline"
    return "auto" if 2 * options.workers <= usable_cores() else "inline"


@contextlib.contextmanager
def engine_session(options: EngineOptions):
    """Starts the engine (for ray: connects to the cluster, or starts a local instance) and
    stops it at the end; raises EngineError at once, before any simulation, if it cannot.
    ``run_jobs`` inside the session uses it (outside one, it opens its own)."""
    if options.engine != "ray":
        yield
        return
    ray = _import_ray(options.ray_address)
    if ray.is_initialized():  # a caller's own Ray session: leave it open
        yield
        return
    _check_reachable(options.ray_address)
    try:
        ray.init(address=options.ray_address, include_dashboard=False, logging_level="WARNING",
                 log_to_driver=False)
    except Exception as e:  # noqa: BLE001  (connection and authentication errors)
        raise EngineError(f"cannot start or join Ray at "
                          f"{options.ray_address or 'a local instance'}: {_short(e)}") from e
    try:
        yield
    finally:
        ray.shutdown()


def add_engine_arguments(parser) -> None:
    """--engine and --ray-address, for the CLIs that run episodes (evaluate, collect)."""
    parser.add_argument("--engine", choices=ENGINES, default="local",
                        help="where episodes run: local (this machine: --workers processes) or "
                             "ray (one Ray task per episode on a Ray cluster; needs the [ray] "
                             "extra) (default: local)")
    parser.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                        help="with --engine ray: the head of a running Ray cluster (ray start "
                             "--head); default: start or join a local Ray instance")


def engine_options(args) -> EngineOptions:
    """EngineOptions from the parsed --engine, --ray-address and --workers."""
    return EngineOptions(engine=args.engine, workers=args.workers, ray_address=args.ray_address)


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], options: EngineOptions,
             describe: Callable[[Any], str] = repr,
             say: Callable[[str], None] = print) -> Iterator[tuple[int, Any]]:
    """Yields (index of the job in `jobs`, fn(job)) as jobs finish; see the module docstring.
    `fn` and the jobs must be picklable for worker processes and Ray (module-level functions,
    dataclasses)."""
    jobs = list(jobs)
    if not jobs:
        return iter(())
    if options.engine == "ray":
        return _run_ray(fn, jobs, options, describe, say)
    if options.workers <= 1 or len(jobs) <= 1:
        return _run_here(fn, jobs, options, describe, say)
    return _run_pool(fn, jobs, options, describe, say)


def in_job_order(results: Iterable[tuple[int, Any]], start: int = 0) -> Iterator[tuple[int, Any]]:
    """(index, result) pairs in index order start, start + 1, ...: results that finish early
    wait here until the ones before them have come."""
    waiting = {}
    following = start
    for index, result in results:
        waiting[index] = result
        while following in waiting:
            yield following, waiting.pop(following)
            following += 1


class _Retries:
    """Counts failures per job: report and run again, or raise after the last retry."""

    def __init__(self, jobs, options: EngineOptions, describe, say):
        self.jobs, self.options, self.describe, self.say = jobs, options, describe, say
        self.failures = [0] * len(jobs)

    def failed(self, index: int, error: str) -> None:
        """Called when job `index` failed; returns if it should run again."""
        self.failures[index] += 1
        what = self.describe(self.jobs[index])
        if self.failures[index] > self.options.retries:
            raise EngineError(f"{what} failed on attempt {self.failures[index]} of "
                              f"{self.options.retries + 1}: {error}")
        self.say(f"{what} failed ({error}); running it again "
                 f"({self.failures[index]} of {self.options.retries} retries)")


def _short(error: BaseException) -> str:
    text = f"{type(error).__name__}: {error}".strip()
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1] if len(lines) <= 1 else f"{lines[0]} ... {lines[-1]}"


# Local engine -----------------------------------------------------------------------------------

def _run_here(fn, jobs, options, describe, say):
    retries = _Retries(jobs, options, describe, say)
    for index, job in enumerate(jobs):
        while True:
            try:
                result = fn(job)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as e:  # noqa: BLE001  (any failure of the job is retried)
                retries.failed(index, _short(e))
                continue
            yield index, result
            break


def worker_init() -> None:
    """Worker processes ignore Ctrl-C (the parent ends them), die with the parent and use one
    torch thread (the simulation uses the other cores)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: workers end when they find the pipe closed
        pass
    _one_thread()


def _one_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def _call(fn, job):
    """Runs in a worker process: the job's result, or its error as text (a worker's exception
    may not pickle)."""
    try:
        return True, fn(job)
    except Exception as e:  # noqa: BLE001
        return False, _short(e) + "\n" + traceback.format_exc(limit=-3)


def _pool_worker(connection) -> None:
    """A local worker process: runs (fn, job) messages until the pipe closes."""
    worker_init()
    while True:
        try:
            message = connection.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        fn, job = message
        connection.send(_call(fn, job))


def _run_pool(fn, jobs, options, describe, say):
    """Each worker process takes one job at a time over its own pipe, so a worker that dies
    (killed, out of memory, a crash in native code) is noticed with the job it held; it is
    replaced and that job runs again."""
    import multiprocessing
    from multiprocessing.connection import wait

    context = multiprocessing.get_context("spawn")  # each worker builds its own diagrams
    retries = _Retries(jobs, options, describe, say)
    waiting = list(range(len(jobs)))  # job indices not yet handed out
    workers: dict = {}  # pipe -> [process, job index it holds or None]

    def start_worker():
        here, there = context.Pipe()
        process = context.Process(target=_pool_worker, args=(there,), daemon=True)
        process.start()
        there.close()
        workers[here] = [process, None]

    try:
        for _ in range(min(options.workers, len(jobs))):
            start_worker()
        remaining = len(jobs)
        while remaining:
            for pipe, slot in workers.items():
                if slot[1] is None and waiting:
                    slot[1] = waiting.pop(0)
                    pipe.send((fn, jobs[slot[1]]))
            ready = set(wait(list(workers) + [slot[0].sentinel for slot in workers.values()]))
            for pipe, slot in list(workers.items()):
                process, index = slot
                if pipe in ready:
                    try:
                        ok, value = pipe.recv()
                    except (EOFError, OSError):  # died: handled below
                        pass
                    else:
                        slot[1] = None
                        if ok:
                            remaining -= 1
                            yield index, value
                        else:
                            retries.failed(index, value.splitlines()[0])
                            waiting.insert(0, index)
                        continue
                if process.sentinel in ready or not process.is_alive():
                    process.join()
                    del workers[pipe]
                    pipe.close()
                    if index is not None:
                        retries.failed(index, f"its worker process died (exit code "
                                              f"{process.exitcode})")
                        waiting.insert(0, index)
                    start_worker()
    finally:
        for pipe, (process, _) in workers.items():
            process.terminate()
        for pipe, (process, _) in workers.items():
            process.join()
            pipe.close()


# Ray engine -------------------------------------------------------------------------------------

def _is_loopback(address: str | None) -> bool:
    host = (address or "").split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "localhost", "::1")


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """A HOST:PORT that does not answer is an error now: ray.init would retry it for minutes."""
    if not address or address in ("auto", "local"):
        return
    host, _, port = address.split("://", 1)[-1].rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"--ray-address {address}: expected HOST:PORT (e.g. 10.0.0.5:6379)")
    import socket

    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise EngineError(f"--ray-address {address}: no Ray head answers there ({e}); start one "
                          f"with ray start --head") from None


def _import_ray(address: str | None = None):
    if _is_loopback(address):
        # Ray turns a loopback --node-ip-address / address into the machine's outward address
        # unless cluster mode is off (ray_constants.ENABLE_RAY_CLUSTER, read when ray is first
        # imported); a head started on 127.0.0.1 is reachable only through 127.0.0.1.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise EngineError("--engine ray needs Ray: pip install -e \".[ray]\" (or pip install "
                          "ray)") from None
    return ray


def _ray_call(fn, job):
    """Runs in a Ray worker: one torch thread per task of 1 CPU."""
    _one_thread()
    return fn(job)


def _run_ray(fn, jobs, options, describe, say):
    with engine_session(options):
        yield from _run_ray_tasks(fn, jobs, options, describe, say)


def _run_ray_tasks(fn, jobs, options, describe, say):
    ray = _import_ray(options.ray_address)
    retries = _Retries(jobs, options, describe, say)
    remote = ray.remote(_ray_call).options(num_cpus=1, max_retries=0, retry_exceptions=False)
    window = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
    pending: dict = {}  # ObjectRef -> job index
    following = 0  # the next job not yet submitted
    again: list[int] = []  # failed jobs to submit again
    try:
        while pending or again or following < len(jobs):
            while len(pending) < window and (again or following < len(jobs)):
                if again:
                    index = again.pop(0)
                else:
                    index, following = following, following + 1
                pending[remote.remote(fn, jobs[index])] = index
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                index = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as e:  # task exception, dead worker or node
                    cause = getattr(e, "cause", None)
                    retries.failed(index, _short(cause if cause is not None else e))
                    again.append(index)
                    continue
                yield index, result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
