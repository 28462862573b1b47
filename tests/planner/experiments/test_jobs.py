"""planner/jobs: the job cache, the local engine, the stall bound, the Ray address."""

import json
import time

import pytest

from planner.experiments.jobs import (
    Job,
    JobCache,
    JobStallError,
    code_version,
    content_key,
    parse_ray_address,
    run_jobs,
)
from sim.errors import SwarmplanError


def square(x: int, marks: str) -> dict:
    """A job that leaves a file behind each time it really runs."""
    from pathlib import Path

    (Path(marks) / f"{x}-{time.monotonic_ns()}").write_text("ran")
    return {"y": x * x}


def sleepy(seconds: float) -> dict:
    time.sleep(seconds)
    return {}


def _jobs(marks, xs):
    return [Job(f"sq__{x}", square, {"x": x, "marks": str(marks)}) for x in xs]


@pytest.mark.parametrize("workers", [0, 2])
def test_results_by_key_and_the_cache_is_reused(tmp_path, workers):
    marks = tmp_path / "marks"
    marks.mkdir()
    cache = JobCache(tmp_path / "jobs")
    got = run_jobs(_jobs(marks, [3, 1, 2]), cache=cache, workers=workers)
    assert list(got) == ["sq__3", "sq__1", "sq__2"]
    assert [r["y"] for r in got.values()] == [9, 1, 4]
    assert len(list(marks.iterdir())) == 3
    assert json.loads(cache.path("sq__2").read_text()) == {"y": 4}
    # a rerun runs only what is missing; a file cut short is run again
    cache.path("sq__1").write_text('{"y": ')
    again = run_jobs(_jobs(marks, [3, 1, 2, 5]), cache=cache, workers=workers)
    assert [r["y"] for r in again.values()] == [9, 1, 4, 25]
    assert len(list(marks.iterdir())) == 5


def test_duplicate_keys_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        run_jobs(_jobs(tmp_path, [1, 1]), cache=JobCache(tmp_path / "c"), workers=0)


@pytest.mark.timeout(120)
def test_a_stalled_run_stops_with_a_typed_error(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(JobStallError, match="no job finished"):
        run_jobs(
            [Job("slow", sleepy, {"seconds": 60.0})],
            cache=JobCache(tmp_path / "c"),
            workers=1,
            stall_timeout_s=1.0,
        )
    assert time.monotonic() - t0 < 45.0  # it does not wait for the 60 s job
    assert not (tmp_path / "c" / "slow.json").exists()


def test_keys_and_code_version():
    assert content_key({"a": 1, "b": [2]}, "x") == content_key({"b": [2], "a": 1}, "x")
    assert content_key({"a": 1}, "x") != content_key({"a": 2}, "x")
    v = code_version()
    assert len(v) == 12 and int(v, 16) >= 0 and code_version() == v
    # per planner: its module and what it imports, transitively
    greedy, exact = (
        code_version("planner.baselines.classical"),
        code_version("planner.exact.planner"),
    )
    assert len({v, greedy, exact}) == 3
    assert (
        code_version("planner.baselines.classical", "planner.base") == greedy
    )  # classical imports base


@pytest.mark.parametrize(
    "text", ["local", "auto", "10.0.0.5:6379", "head-node.lan:6379", "ray://10.0.0.5:10001"]
)
def test_ray_addresses(text):
    assert parse_ray_address(text) == text


@pytest.mark.parametrize("text", ["", "somewhere", "http://x:1", "host:", "a b:1"])
def test_bad_ray_address_names_the_option(text):
    with pytest.raises(SwarmplanError, match="--ray-address"):
        parse_ray_address(text)


def pid_then_sleep(marks: str, seconds: float) -> dict:
    """A job that says which process runs it, then takes long."""
    import os
    from pathlib import Path

    (Path(marks) / f"worker-{os.getpid()}").write_text("started")
    time.sleep(seconds)
    return {}


_RUNNER = """
import sys
from planner.experiments.jobs import Job, JobCache, run_jobs
from tests.planner.experiments.test_jobs import pid_then_sleep
run_jobs([Job("long", pid_then_sleep, {"marks": sys.argv[1], "seconds": 120.0})],
         cache=JobCache(sys.argv[2]), workers=1)
"""


def _alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.timeout(120)
def test_sigterm_stops_the_run_and_its_workers(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    marks = tmp_path / "marks"
    marks.mkdir()
    root = Path(__file__).resolve().parents[3]
    proc = subprocess.Popen(
        [sys.executable, "-c", _RUNNER, str(marks), str(tmp_path / "c")], cwd=root
    )
    try:
        deadline = time.monotonic() + 60.0
        while not list(marks.iterdir()) and time.monotonic() < deadline:
            time.sleep(0.1)
        started = list(marks.iterdir())
        assert started, "the worker did not start its job within 60 s"
        worker = int(started[0].name.split("-")[1])
        assert _alive(worker)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 20.0
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(worker), "the pool's worker outlived the run"
        assert not (tmp_path / "c" / "long.json").exists()
    finally:
        if proc.poll() is None:
            proc.kill()
