"""Issue 13's rough edges of ``swarmplan serve`` and ``swarmplan demo``, through the real command.

Each bad flag must end the command with a nonzero exit, one ``swarmplan: error:`` line per bad
flag naming it and the fix, no traceback -- and, for ``serve``, before the service starts: the
URL and the API key are never printed for a run that cannot start.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

#: a bad flag is refused before the service starts; on a loaded 2-core machine the command
#: still imports torch & co. (the planner check), so this bounds the import, not a startup
TIMEOUT_S = 180.0


def _cmd() -> list[str]:
    exe = Path(sys.executable).with_name("swarmplan")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "api.cli"]


def _run(tmp_path: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SWARMPLAN_")}
    # a loopback ground-station port of its own: never the default 0.0.0.0:14550
    return subprocess.run(
        _cmd() + list(argv),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=tmp_path,
        env=env,
    )


def _errors(p: subprocess.CompletedProcess, n: int = 1) -> list[str]:
    text = p.stdout + p.stderr
    assert p.returncode not in (0, None), text
    assert "Traceback" not in text, text
    assert "API key" not in text and "control center on" not in text, (
        "printed the URL/key, then failed"
    )
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == n, text
    assert all(ln.startswith("swarmplan: error: ") for ln in lines), text
    return lines


def _serve(tmp_path: Path, *argv: str) -> subprocess.CompletedProcess:
    # port 0 unless the test gives one: the default 8000 may be held by another service here
    port = [] if "--port" in argv else ["--port", "0"]
    return _run(tmp_path, "serve", "--mavlink-url", "udpin://127.0.0.1:0", *port, *argv)


def test_serve_bad_database_url_fails_fast(tmp_path):
    # issue 13: a 62-line traceback, after the URL and the key were printed
    (line,) = _errors(_serve(tmp_path, "--database-url", "bogus://x"))
    assert "--database-url" in line and "bogus" in line and "sqlite:///" in line


@pytest.mark.parametrize(
    ("argv", "flags"),
    [
        (["--port", "70000"], ["--port"]),
        (["--emulate", "1000"], ["--emulate"]),
        (["--speedup", "-1"], ["--speedup"]),
        (["--vehicles", "300"], ["--vehicles"]),  # named as the flag, not its variable
        (
            ["--port", "70000", "--emulate", "1000", "--speedup", "0"],
            ["--port", "--emulate", "--speedup"],
        ),
    ],
)
def test_serve_out_of_range_flags_one_line_each(tmp_path, argv, flags):
    # issue 13: a raw pydantic dump naming the Settings field, not the flag
    lines = _errors(_serve(tmp_path, *argv), n=len(flags))
    for flag, line in zip(flags, lines, strict=True):
        assert line.startswith(f"swarmplan: error: {flag}: "), line
        assert "outside" in line and "pydantic" not in line and "validation error" not in line


def test_a_second_serve_on_a_held_database_is_refused_before_printing(tmp_path):
    # issue 25 §2: a second serve printed its URL and a new API key, then "startup failed"
    from api.store.db import acquire_service_lock, make_engine

    db = tmp_path / "held.db"
    engine = make_engine(f"sqlite:///{db}")
    try:
        acquire_service_lock(engine)  # the first service
        (line,) = _errors(_serve(tmp_path, "--database-url", f"sqlite:///{db}"))
    finally:
        engine.dispose()
    assert "--database-url" in line and "in use by another swarmplan service" in line


def test_serve_port_in_use_is_checked_before_printing(tmp_path):
    # issue 13: the URL and the key were printed, then uvicorn's [Errno 98]
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        (line,) = _errors(
            _serve(
                tmp_path,
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--database-url",
                f"sqlite:///{tmp_path / 'x.db'}",
            )
        )
    assert "--port" in line and str(port) in line and "in use" in line


def test_serve_unknown_planner_is_refused(tmp_path):
    (line,) = _errors(_serve(tmp_path, "--planner", "foo"))
    assert "--planner" in line and "'foo'" in line and "greedy" in line and "pomo" in line


def test_demo_unknown_planner_is_refused(tmp_path):
    # issue 13: `demo --planner foo` flew greedy silently and exited 0
    (line,) = _errors(_run(tmp_path, "demo", "--planner", "foo", "--timeout-s", "30"))
    assert "--planner" in line and "'foo'" in line and "greedy" in line and "pomo" in line


def test_demo_out_of_range_flags(tmp_path):
    lines = _errors(_run(tmp_path, "demo", "--speedup", "0", "--timeout-s", "-1"), n=2)
    assert "--speedup" in lines[0] and "--timeout-s" in lines[1]


def test_a_flag_is_named_in_full_and_a_bad_one_gets_its_commands_usage(tmp_path):
    # issue 24: `--uav 3` was taken as `--uavs 3`; `plan --grid 8x8` printed the root's usage
    for argv in (["plan", "--uav", "3"], ["plan", "--grid", "8x8"]):
        p = _run(tmp_path, *argv)
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        assert "usage: swarmplan plan " in p.stderr, p.stderr
        assert f"swarmplan plan: error: unrecognized arguments: {' '.join(argv[1:])}" in p.stderr
