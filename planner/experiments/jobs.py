"""The jobs of an experiment, their on-disk cache, and the engines that run them.

An experiment (``swarmplan experiment paper`` or ``heldout``) is a list of independent
:class:`Job` s: one training run of a learner, one evaluation case of a planner. Each job is a
module-level function of JSON-able keyword arguments that returns a JSON-able dict, so that any
engine can run it and the result can be cached:

* :class:`JobCache` keeps each finished job's result as ``<folder>/<key>.json``; a run that
  finds a job's file reuses it (an interrupted run picks up where it stopped). The key is the
  job's identity: the paper's jobs use ``<scale>__<algo>__<seed>``; the held-out jobs add a hash
  of the scenario's content, the algorithm, its time limit and the :func:`code_version` of the
  planner's code (:func:`content_key`), so that editing one planner reruns only its jobs.
* The local engine (the default, needs nothing) spreads the jobs over a pool of ``workers``
  spawned processes on this machine.
* The Ray engine runs every job as a Ray task (the ``ray`` extra:
  ``pip install 'swarmplan[ray]'``). ``--ray-address local`` starts a private Ray on this
  machine with ``workers`` CPUs; ``auto`` joins the cluster this machine is a node of (started
  with ``ray start``); ``HOST:PORT`` joins the cluster whose head listens there (its GCS port,
  6379 by default, from a node of the cluster), and ``ray://HOST:PORT`` connects through Ray
  Client (port 10001) from outside it. Every node needs the same swarmplan installed. Results
  are the same as the local engine's for the same seeds: a job's result depends only on its
  arguments.

Every wait is bounded: when no job finishes within ``stall_timeout_s``, the run stops with
:class:`JobStallError` (the jobs finished so far stay in the cache).
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import logging
import multiprocessing as mp
import re
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from sim.errors import SwarmplanError

__all__ = [
    "Job",
    "JobCache",
    "JobStallError",
    "RayUnavailableError",
    "code_version",
    "content_key",
    "parse_ray_address",
    "run_jobs",
]

log = logging.getLogger(__name__)

#: a run stops when no job has finished for this long (s); the longest paper job takes ~1 h
DEFAULT_STALL_TIMEOUT_S = 4 * 3600.0
_HOST_PORT = re.compile(r"^(ray://)?[A-Za-z0-9_.\-]+:\d{1,5}$")


class JobStallError(SwarmplanError, TimeoutError):
    """No job finished within the stall timeout; the finished ones are cached."""


class RayUnavailableError(SwarmplanError, ImportError):
    """``--ray-address`` was given but Ray is not installed."""


@dataclass(frozen=True)
class Job:
    """One unit of an experiment.

    :param key: the job's identity and cache file stem (letters, digits, ``_.-``).
    :param fn: a module-level function (picklable by reference) returning a JSON-able dict.
    :param kwargs: its JSON-able keyword arguments.
    """

    key: str
    fn: Callable[..., dict[str, Any]]
    kwargs: dict[str, Any] = field(default_factory=dict)

    def run(self) -> dict[str, Any]:
        return self.fn(**self.kwargs)


class JobCache:
    """Finished jobs' results as ``folder/<key>.json``."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        p = self.path(key)
        if not p.exists():
            return None
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError:  # a file cut short by a kill: run the job again
            log.warning("job cache: %s is unreadable; running the job again", p)
            return None

    def put(self, key: str, result: dict[str, Any]) -> None:
        tmp = self.path(key).with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result))
        tmp.replace(self.path(key))  # atomic: a reader never sees half a file


_ROOT = Path(__file__).resolve().parents[2]
#: the files (relative to the repository) of the command line, the job engine and the reports
_REPORT_ONLY = {
    "planner/cli.py",
    "planner/experiments/jobs.py",
    "planner/experiments/stats.py",
    "planner/experiments/paper/run.py",
    "planner/experiments/paper/jobs.py",
    "planner/experiments/paper/report.py",
    "planner/experiments/heldout/run.py",
}


def _module_file(name: str) -> Path | None:
    """The source file of module ``name`` when it is part of this repository (found by its
    path, without importing anything)."""
    base = _ROOT.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imports(path: Path) -> set[str]:
    """Every module named by an import statement of ``path`` (function-level ones included)."""
    import ast

    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)  # submodules
    return names


@lru_cache(maxsize=64)
def code_version(*modules: str, files: tuple[Path, ...] = ()) -> str:
    """12 hex digits that change when the code behind a job's numbers changes.

    With ``modules``: the source of those modules and of every module of this repository they
    import, transitively (imports inside functions included), plus ``files`` (e.g. a planner's
    shipped policy). Without: every ``*.py`` of ``sim/`` and ``planner/`` and every file of
    ``planner/policies/`` (the MAVLink emulator and the report modules are left out: they do
    not change a job's numbers).
    """
    if modules:
        seen: dict[str, Path] = {}
        todo = list(modules)
        while todo:
            name = todo.pop()
            path = _module_file(name)
            if path is None or str(path) in seen:
                continue
            seen[str(path)] = path
            todo.extend(_imports(path))
        paths = sorted(seen.values()) + sorted(Path(f).resolve() for f in files)
    else:
        paths = sorted(
            [p for p in (_ROOT / "sim").rglob("*.py") if "emulator" not in p.parts]
            + [
                p
                for p in (_ROOT / "planner").rglob("*.py")
                if p.relative_to(_ROOT).as_posix() not in _REPORT_ONLY
            ]
            + [p for p in (_ROOT / "planner" / "policies").rglob("*") if p.is_file()]
        )
    h = hashlib.sha256()
    for p in paths:
        h.update(str(p.relative_to(_ROOT) if _ROOT in p.parents else p).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def content_key(*parts: Any) -> str:
    """A 16-hex-digit hash of JSON-able ``parts`` (keys sorted), for cache keys."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parse_ray_address(text: str | None) -> str | None:
    """Validate ``--ray-address``: ``None`` (local process pool), ``local``, ``auto``,
    ``HOST:PORT`` or ``ray://HOST:PORT``; raises :class:`SwarmplanError` naming the option."""
    if text is None:
        return None
    t = text.strip()
    if t in ("local", "auto") or _HOST_PORT.match(t):
        return t
    raise SwarmplanError(
        f"--ray-address: {text!r} is not an address; give local, auto, HOST:PORT (a cluster's "
        "head, e.g. 10.0.0.5:6379) or ray://HOST:PORT (Ray Client)"
    )


def run_jobs(
    jobs: Sequence[Job],
    *,
    cache: JobCache,
    workers: int = 2,
    ray_address: str | None = None,
    progress: str | None = None,
    stall_timeout_s: float = DEFAULT_STALL_TIMEOUT_S,
) -> dict[str, dict[str, Any]]:
    """Run every job not yet in ``cache`` and return all results by key.

    :param jobs: the jobs; keys must be unique.
    :param cache: where finished results are kept (and reused from).
    :param workers: local engine: processes (0 runs the jobs one by one in this process);
        ``ray_address="local"``: the CPUs of the private Ray.
    :param ray_address: ``None`` for the local engine, else see :func:`parse_ray_address`.
    :param progress: a progress bar with this title (``None``: none).
    :param stall_timeout_s: stop with :class:`JobStallError` when no job finishes for this long.
    """
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError("run_jobs: job keys must be unique")
    results: dict[str, dict[str, Any]] = {}
    todo: list[Job] = []
    for job in jobs:
        hit = cache.get(job.key)
        if hit is not None:
            results[job.key] = hit
        else:
            todo.append(job)
    bar = None
    if progress is not None:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), initial=len(results), desc=progress, unit="job")

    def done(job: Job, res: dict[str, Any]) -> None:
        results[job.key] = res
        cache.put(job.key, res)
        log.info("job %s done", job.key)
        if bar is not None:
            bar.update(1)

    try:
        if not todo:
            pass
        elif (address := parse_ray_address(ray_address)) is not None:
            _run_ray(todo, address, workers, stall_timeout_s, done)
        elif workers <= 0:
            for job in todo:
                done(job, job.run())
        else:
            _run_pool(todo, workers, stall_timeout_s, done)
    finally:
        if bar is not None:
            bar.close()
    return {k: results[k] for k in keys}


def _run_pool(
    todo: list[Job], workers: int, stall_s: float, done: Callable[[Job, dict], None]
) -> None:
    ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
    failed = True
    # `kill PID` (SIGTERM) would end this process without its `finally` and leave the spawned
    # workers running their jobs: while the pool runs, SIGTERM stops the run as Ctrl-C does
    on_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm) if on_main else None
    try:
        pending = {ex.submit(job.fn, **job.kwargs): job for job in todo}
        while pending:
            finished, _ = cf.wait(pending, timeout=stall_s, return_when=cf.FIRST_COMPLETED)
            if not finished:
                raise JobStallError(
                    f"no job finished in {stall_s:.0f} s; {len(pending)} still running "
                    f"(first: {next(iter(pending.values())).key})"
                )
            for f in finished:
                done(pending.pop(f), f.result())
        failed = False
    finally:
        if failed:  # an error, a stall or an interrupt: drop the queued jobs, stop the running
            _terminate(ex)
        ex.shutdown(wait=True, cancel_futures=True)
        if on_main:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _stop_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)  # the exit status a shell reports for a SIGTERM'd process


def _terminate(ex: cf.ProcessPoolExecutor) -> None:
    """Stop the pool's worker processes now (a stalled job would otherwise keep the program
    alive until it ends)."""
    if hasattr(ex, "terminate_workers"):  # Python >= 3.14
        ex.terminate_workers()
        return
    # before 3.14 the executor has no public way to stop its workers
    for proc in list((getattr(ex, "_processes", None) or {}).values()):
        proc.terminate()


def _call(fn: Callable[..., dict[str, Any]], kwargs: dict[str, Any]) -> dict[str, Any]:
    """What a Ray task runs: one job."""
    return fn(**kwargs)


def _run_ray(
    todo: list[Job], address: str, workers: int, stall_s: float, done: Callable[[Job, dict], None]
) -> None:
    try:
        import ray
    except ImportError:
        raise RayUnavailableError(
            "--ray-address needs Ray: pip install 'swarmplan[ray]' (or leave --ray-address out "
            "to use the local process pool)"
        ) from None
    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_call)
        pending = {task.remote(job.fn, job.kwargs): job for job in todo}
        try:
            last = time.monotonic()
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=min(stall_s, 30.0))
                if not ready:
                    if time.monotonic() - last > stall_s:
                        raise JobStallError(
                            f"no Ray task finished in {stall_s:.0f} s; {len(pending)} pending"
                        )
                    continue
                last = time.monotonic()
                for ref in ready:
                    done(pending.pop(ref), ray.get(ref, timeout=stall_s))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()
