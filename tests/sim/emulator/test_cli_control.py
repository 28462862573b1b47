"""``swarmplan emulate`` (a real subprocess, Ctrl-C), the HTTP control port, the async form,
and ``swarmplan bench emulator``."""

from __future__ import annotations

import asyncio
import json
import select
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from api.cli import main
from sim.emulator import (
    EmulatorError,
    EmulatorNotRunningError,
    EmulatorSwarm,
    UnknownVehicleError,
    VehiclePhase,
)
from sim.emulator.testing import RawGcs

pytestmark = pytest.mark.timeout(60)


def _http(method: str, url: str) -> tuple[int, dict]:
    req = urllib.request.Request(url, method=method)
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_control_port_spawn_kill_fault(gcs) -> None:
    with EmulatorSwarm(2, base_port=0, gcs_port=gcs.port, control_port=0) as swarm:
        base = f"http://127.0.0.1:{swarm.control_port}"
        status, body = _http("GET", f"{base}/vehicles")
        assert status == 200 and [v["sysid"] for v in body["vehicles"]] == [1, 2]
        first = body["vehicles"][0]
        assert first["mode"] == "hold" and first["phase"] == "active" and first["landed"] is True
        status, body = _http("POST", f"{base}/spawn")
        assert status == 200 and body["sysid"] == 3 and body["port"] == swarm.ports[3]
        gcs.discover([1, 2, 3])
        assert _http("POST", f"{base}/kill?sysid=1")[0] == 200
        assert swarm.vehicle_state(1).phase is VehiclePhase.KILLED
        status, body = _http(
            "POST", f"{base}/fault?sysid=2&battery_fraction=0.5&packet_loss_pct=10"
        )
        assert status == 200, body
        assert swarm.vehicle_state(2).battery_fraction == pytest.approx(0.5)
        assert _http("POST", f"{base}/fault?sysid=2&packet_loss_pct=200")[0] == 400
        assert _http("POST", f"{base}/fault?sysid=2&bogus=1")[0] == 400
        assert _http("GET", f"{base}/state?sysid=42")[0] == 404
        assert _http("GET", f"{base}/nowhere")[0] == 404
        status, body = _http("GET", f"{base}/state?sysid=2")
        assert status == 200 and body["sysid"] == 2


def test_api_errors_and_async_form() -> None:
    with pytest.raises(EmulatorError, match="speedup"):
        EmulatorSwarm(1, speedup=0)
    with pytest.raises(EmulatorError, match="n_vehicles"):
        EmulatorSwarm(300)
    with pytest.raises(EmulatorError, match="stream_rates_hz"):
        EmulatorSwarm(1, stream_rates_hz={"NOPE": 1})
    idle = EmulatorSwarm(1, base_port=0, gcs_port=None)
    with pytest.raises(EmulatorNotRunningError):
        idle.add_vehicle()

    async def run() -> None:
        async with EmulatorSwarm(2, base_port=0, gcs_port=None) as swarm:
            assert sorted(swarm.ports) == [1, 2]
            assert swarm.add_vehicle() == 3  # from the loop thread itself: runs inline
            with pytest.raises(UnknownVehicleError):
                swarm.kill(9)
            snap = await swarm.await_until(3, lambda s: s.sim_time_s > 0.05, timeout_s=5)
            assert snap.phase is VehiclePhase.ACTIVE
            with pytest.raises(EmulatorError, match="await_until"):
                swarm.wait_until(3, lambda s: True, timeout_s=1)
        assert swarm.ports == {}

    asyncio.run(asyncio.wait_for(run(), 10))


def test_port_in_use_is_a_clear_error(gcs) -> None:
    with EmulatorSwarm(1, base_port=0, gcs_port=gcs.port) as first:
        taken = first.ports[1]
        with pytest.raises(EmulatorError, match="cannot bind"):
            EmulatorSwarm(1, base_port=taken, gcs_port=gcs.port).start()


def test_emulate_command_runs_until_ctrl_c() -> None:
    gcs = RawGcs()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "api.cli",
            "emulate",
            "--vehicles",
            "2",
            "--base-port",
            "0",
            "--gcs-port",
            str(gcs.port),
            "--speedup",
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        gcs.discover([1, 2], timeout_s=15.0)
        assert gcs.command(2, 400, 1, timeout_s=5.0) == 0  # a loaded machine may be slow
        # wait for the start-up line, so that Ctrl-C comes while it runs, not while it prints
        assert proc.stderr is not None
        lines: list[str] = []
        deadline = time.monotonic() + 10.0
        while not any("2 vehicles" in line for line in lines) and time.monotonic() < deadline:
            ready, _, _ = select.select(
                [proc.stderr], [], [], max(0.0, deadline - time.monotonic())
            )
            if ready:
                lines.append(proc.stderr.readline())
        assert any("2 vehicles" in line for line in lines), lines
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert time.monotonic() - t0 < 8  # a clean, bounded stop (SIGINT -> stop() -> exit)
        assert "stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
        gcs.close()


def test_bench_emulator_json(capsys) -> None:
    assert main(["bench", "emulator", "--vehicles", "5", "--duration-s", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"vehicles", "telemetry_hz", "achieved_rate_hz", "cpu_fraction_one_core"} <= set(out)
    assert out["vehicles"] == 5 and out["vehicles_heard"] == 5
    assert out["achieved_rate_hz"] == pytest.approx(10.0, rel=0.2)
