"""Kill the service (SIGKILL) mid-mission and start it again: the mission, its plans and its
events come back from the database, the service reconciles with the vehicles (downloads their
missions) and the mission carries on to its end."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys

import httpx
import pytest

try:
    from sim.emulator import EmulatorSwarm
except ImportError:  # pragma: no cover - before the package exports it
    from sim.emulator.swarm import EmulatorSwarm


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(
    *, http_port: int, mav_port: int, db: str, key: str, log, args=(), env_extra=None
) -> subprocess.Popen:
    env = {
        **os.environ,
        "SWARMPLAN_API_KEYS": key,
        "SWARMPLAN_PLANNER": "greedy",
        "SWARMPLAN_HEARTBEAT_TIMEOUT_S": "2",
        "SWARMPLAN_RECONCILE_TIMEOUT_S": "5",
        **(env_extra or {}),
    }
    cmd = [
        sys.executable,
        "-m",
        "api.cli",
        "serve",
        "--port",
        str(http_port),
        "--mavlink-url",
        f"udpin://127.0.0.1:{mav_port}",
        "--database-url",
        f"sqlite:///{db}",
        *args,
    ]
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=os.getcwd())


#: Bounds that hold on a loaded 2-core machine (issue 13: the old 30 s start and 60 s flight
#: bounds timed out while four other jobs shared the cores). A cold ``serve`` imports torch and
#: loads the planners: ~5 s idle, past 30 s loaded. The flight is bounded by progress, not by a
#: wall-clock guess: it fails when no cell is visited for STALL_S, or after FLIGHT_CAP_S in all.
START_S = 150.0
STALL_S = 60.0
FLIGHT_CAP_S = 300.0


def _wait_progressing(
    what,
    done,
    progress,
    *,
    stall_s: float,
    cap_s: float,
    period_s: float = 0.2,
    describe=lambda: "",
):
    """Poll until ``done()`` is truthy (returned); fail when ``progress()`` has not changed for
    ``stall_s`` or after ``cap_s`` in all."""
    import time

    t0 = last_t = time.monotonic()
    last = progress()
    while True:
        value = done()
        if value:
            return value
        now = time.monotonic()
        p = progress()
        if p != last:
            last, last_t = p, now
        if now - last_t > stall_s:
            raise AssertionError(
                f"no progress for {stall_s} s waiting for {what} (progress {last}); {describe()}"
            )
        if now - t0 > cap_s:
            raise AssertionError(f"timed out after {cap_s} s waiting for {what} (progress {last})")
        time.sleep(period_s)


def _progress(m: dict) -> tuple[int, int, int]:
    """What moves while a mission flies: cells visited, plan items passed, events."""
    return (
        sum(u["visits"] for u in m["uavs"]),
        sum(u["plan_index"] for u in m["uavs"]),
        len(m["events"]),
    )


@pytest.mark.slow
# two cold starts (up to START_S each) + a flight bounded by FLIGHT_CAP_S + shutdowns
@pytest.mark.timeout(2 * START_S + FLIGHT_CAP_S + 60)
def test_kill_and_restart_mid_mission(tmp_path, wait_for):
    """No retry: the stall seen about one run in three (a vehicle that was landing when the
    restarted service sent it a mission stayed on the ground 'flying' for ever) is fixed -- the
    reconciler re-flies vehicles found on the ground, and the tick flies again (bounded) a
    'flying' vehicle that stays on the ground with its plan unfinished."""
    _kill_and_restart(tmp_path, wait_for)


def _kill_and_restart(tmp_path, wait_for):
    http_port, mav_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    key = "restart-key-0123456789"
    auth = {"Authorization": f"Bearer {key}"}
    db = str(tmp_path / "svc.db")
    base = f"http://127.0.0.1:{http_port}"
    emu = EmulatorSwarm(
        3,
        base_port=0,
        gcs_port=mav_port,
        home_lat_lon=(25.3, 51.5),
        speedup=10.0,
        recharge_s=None,
        gcs_timeout_s=30.0,
    )
    emu.start()
    procs = []
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115
    try:

        def up():
            try:
                return (
                    httpx.get(f"{base}/health", headers=auth, timeout=1.0).json()["vehicles"] >= 3
                )
            except (httpx.HTTPError, ValueError, KeyError):
                return False

        procs.append(_serve(http_port=http_port, mav_port=mav_port, db=db, key=key, log=log))
        wait_for("the service with 3 vehicles", up, timeout_s=START_S, period_s=0.2)
        r = httpx.post(f"{base}/missions", json={"planner": "greedy"}, headers=auth, timeout=10)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]

        def mission():
            return httpx.get(f"{base}/missions/{mid}", headers=auth, timeout=5).json()

        wait_for(
            "a few visits",
            lambda: sum(u["visits"] for u in mission()["uavs"]) >= 3,
            timeout_s=STALL_S,
        )
        before = mission()
        assert before["state"] == "flying"
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=10)

        procs.append(_serve(http_port=http_port, mav_port=mav_port, db=db, key=key, log=log))
        wait_for("the restarted service", up, timeout_s=START_S, period_s=0.2)
        after = mission()
        assert after["id"] == mid and after["created_at"] == before["created_at"]
        assert len(after["events"]) >= len(before["events"])
        assert [e["id"] for e in after["events"][: len(before["events"])]] == [
            e["id"] for e in before["events"]
        ]
        assert (
            sum(map(sum, after["visits"])) >= sum(map(sum, before["visits"])) - 1
        )  # at most the last unsaved visit
        plan = httpx.get(f"{base}/missions/{mid}/plan", headers=auth, timeout=5).json()
        assert plan["version"] >= before["plan_version"]

        def reconciled():
            x = mission()
            return x if any(e["kind"] == "reconciled" for e in x["events"]) else None

        m = wait_for("reconciliation", reconciled, timeout_s=STALL_S)
        kinds = [e["kind"] for e in m["events"]]
        assert "resumed" in kinds
        rec = [e for e in m["events"] if e["kind"] == "reconciled"]
        assert rec and all(e["data"].get("items", 0) > 0 for e in rec if "items" in e["data"])
        print("RECONCILED", [e["reason"] for e in rec])
        end = _wait_progressing(
            "the mission to end",
            lambda: (
                (x := mission())["state"] in ("completed", "failed", "aborted", "interrupted") and x
            ),
            lambda: _progress(mission()),
            describe=lambda: (
                [(e["kind"], e["sysid"], e["reason"][:80]) for e in mission()["events"][-10:]]
                + [(u["sysid"], u["state"]) for u in mission()["uavs"]]
            ),
            stall_s=STALL_S,
            cap_s=FLIGHT_CAP_S,
        )
        # issue 12 §5: resumed to its end, 'completed' only with the demand met
        unmet = sum(s["remaining"] for s in end["strategic"])
        assert end["state"] in ("completed", "interrupted"), (end["state"], end["reason"])
        assert (end["state"] == "completed") == (unmet == 0), (end["state"], unmet)
        assert sum(map(sum, end["visits"])) > sum(map(sum, before["visits"]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=5)
        emu.stop()
        log.close()
        print((tmp_path / "serve.log").read_text()[-3000:])


@pytest.mark.slow
@pytest.mark.timeout(STALL_S + FLIGHT_CAP_S + 120)
def test_a_restart_with_a_fresh_swarm_never_completes_with_demand_unmet(settings_factory, wait_for):
    """Issue 12 §5: the service and its built-in emulator stop mid-mission and start again, so
    the vehicles come back on the ground at home with no mission on board. The mission resumes
    (its vehicles fly again from where the figures stand) or ends ``interrupted`` with the
    figures it observed -- never ``completed`` with demand unmet (before: every vehicle was
    booked 'finished' and the mission 'completed' at the satisfaction it had when it stopped)."""
    from fastapi.testclient import TestClient

    from api.main import create_app
    from tests.api.conftest import AUTH

    fly = dict(
        emulate=3,
        emulator_speedup=10.0,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
        mission_timeout_s=240.0,
    )

    def mission(client, mid):
        return client.get(f"/missions/{mid}").json()

    with TestClient(create_app(settings_factory(**fly)), headers=AUTH) as client:
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=20)
        r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 3})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        before = wait_for(
            "a few visits",
            lambda: (
                (m := mission(client, mid))["state"] == "flying"
                and sum(u["visits"] for u in m["uavs"]) >= 3
                and m
            ),
            timeout_s=STALL_S,
        )
    # the service stopped with its emulator; the mission is still 'flying' in the database
    with TestClient(
        create_app(settings_factory(**fly, reconcile_timeout_s=20.0)), headers=AUTH
    ) as client:
        end = _wait_progressing(
            "the resumed mission to end",
            lambda: (m := mission(client, mid))["state"] not in ("flying", "uploading") and m,
            lambda: _progress(mission(client, mid)),
            describe=lambda: [
                (e["kind"], e["sysid"], e["reason"][:80]) for e in mission(client, mid)["events"]
            ][-12:],
            stall_s=STALL_S,
            cap_s=FLIGHT_CAP_S,
        )
    kinds = [e["kind"] for e in end["events"]]
    assert "resumed" in kinds and "reconciled" in kinds, kinds
    unmet = sum(s["remaining"] for s in end["strategic"])
    assert end["state"] in ("completed", "interrupted"), (end["state"], end["reason"])
    if end["state"] == "completed":
        assert unmet == 0 and end["demand_satisfaction"] == 1.0, (unmet, end["reason"])
    else:
        assert unmet > 0 and end["demand_satisfaction"] < 1.0, (unmet, end["reason"])
    # its true figures: what was observed, before the stop and after the restart
    assert sum(map(sum, end["visits"])) == sum(u["visits"] for u in end["uavs"])
    assert sum(map(sum, end["visits"])) >= sum(map(sum, before["visits"]))
    # it resumed: the vehicles on the ground flew again and visited more cells
    assert any(e["kind"] == "replanned" and "restart" in e["reason"] for e in end["events"])
    assert sum(map(sum, end["visits"])) > sum(map(sum, before["visits"])), end["reason"]


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


@pytest.mark.slow
@pytest.mark.timeout(2 * START_S + STALL_S + FLIGHT_CAP_S + 60)
def test_kill_9_with_the_built_in_emulator_never_completes_with_demand_unmet(tmp_path, wait_for):
    """Issue 12 §5 as the hostile tester ran it: ``serve --emulate 3``, kill -9 mid-mission, serve
    again -- the emulator dies with the service, so the restart finds fresh vehicles on the
    ground at home. Before: 'completed' at the satisfaction of the moment of the kill (0.28 in
    the issue). Now the mission resumes, and ends 'completed' only with its demand met."""
    http_port, mav_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    key = "restart-key-0123456789"
    auth = {"Authorization": f"Bearer {key}"}
    base = f"http://127.0.0.1:{http_port}"
    key_file = tmp_path / "mavlink.key"
    key_file.write_text("ab" * 32)  # 64 hex digits: the signing key both runs share
    key_file.chmod(0o600)
    serve = dict(
        http_port=http_port,
        mav_port=mav_port,
        db=str(tmp_path / "svc.db"),
        key=key,
        args=("--emulate", "3", "--speedup", "10"),
        env_extra={
            "SWARMPLAN_SIGNING_KEY_FILE": str(key_file),
            "SWARMPLAN_RECONCILE_TIMEOUT_S": "30",  # the emulator starts after the reconciler
        },
    )

    def up():
        try:
            return httpx.get(f"{base}/health", headers=auth, timeout=1.0).json()["vehicles"] >= 3
        except (httpx.HTTPError, ValueError, KeyError):
            return False

    def mission():
        return httpx.get(f"{base}/missions/{mid}", headers=auth, timeout=5).json()

    procs = []
    log = open(tmp_path / "serve.log", "wb")  # noqa: SIM115
    try:
        procs.append(_serve(log=log, **serve))
        wait_for("the service with 3 vehicles", up, timeout_s=START_S, period_s=0.2)
        r = httpx.post(f"{base}/missions", json={"planner": "greedy"}, headers=auth, timeout=30)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        before = wait_for(
            "a few visits",
            lambda: (
                (m := mission())["state"] == "flying"
                and sum(u["visits"] for u in m["uavs"]) >= 3
                and m
            ),
            timeout_s=STALL_S,
        )
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=10)
        procs.append(_serve(log=log, **serve))
        wait_for("the restarted service", up, timeout_s=START_S, period_s=0.2)
        end = _wait_progressing(
            "the resumed mission to end",
            lambda: (x := mission())["state"] not in ("flying", "uploading") and x,
            lambda: _progress(mission()),
            describe=lambda: [
                (e["kind"], e["sysid"], e["reason"][:80]) for e in mission()["events"]
            ][-12:],
            stall_s=STALL_S,
            cap_s=FLIGHT_CAP_S,
        )
    finally:
        _stop(procs)
        log.close()
        print((tmp_path / "serve.log").read_text()[-3000:])
    kinds = [e["kind"] for e in end["events"]]
    assert "resumed" in kinds and "reconciled" in kinds, kinds
    unmet = sum(s["remaining"] for s in end["strategic"])
    assert end["state"] in ("completed", "interrupted"), (end["state"], end["reason"])
    assert (end["state"] == "completed") == (unmet == 0), (end["state"], unmet, end["reason"])
    assert sum(map(sum, end["visits"])) == sum(u["visits"] for u in end["uavs"])
    assert sum(map(sum, end["visits"])) > sum(map(sum, before["visits"]))  # it flew again
