"""Telemetry first (issue 12 §1): the ground station runs on its own thread and event loop, so
a service loop kept busy -- here blocked outright for twice the heartbeat timeout, the worst
an HTTP handler can do -- delays no heartbeat: no vehicle is declared lost, and the link's
heartbeat watch ran on time all along."""

from __future__ import annotations

import threading
import time

from fastapi.testclient import TestClient

from api.main import create_app
from mavlink_bridge.events import EventKind


def test_a_blocked_service_loop_loses_no_vehicle(settings_factory, wait_for, auth):
    settings = settings_factory(
        emulate=2, emulator_speedup=5.0, heartbeat_timeout_s=1.5, emulator_recharge_s=None
    )
    app = create_app(settings)
    with TestClient(app) as client:
        wait_for(
            "2 vehicles",
            lambda: client.get("/vehicles", headers=auth).json()["count"] >= 2,
            timeout_s=10,
        )
        gs = app.state.control.fleet.gs
        assert gs._tasks and all(not t.done() for t in gs._tasks)
        link_loop = gs._tasks[0].get_loop()
        seen: list[float] = []

        def probe() -> None:  # in the link thread, while the service loop is blocked
            seen.append(time.monotonic())

        t0 = time.monotonic()
        blocker = threading.Thread(target=lambda: client.portal.call(time.sleep, 3.0))
        blocker.start()
        time.sleep(0.5)
        msgs0 = {s: gs._vehicles[s].msgs for s in (1, 2)}
        link_loop.call_soon_threadsafe(probe)
        time.sleep(1.5)
        link_loop.call_soon_threadsafe(probe)
        blocker.join(10)
        blocked_s = time.monotonic() - t0
        assert blocked_s >= 3.0
        assert len(seen) == 2 and seen[1] - t0 < 2.9, "the link loop waited for the service loop"
        assert all(gs._vehicles[s].msgs > msgs0[s] for s in (1, 2)), "no telemetry while blocked"
        time.sleep(0.5)
        left = [e for e in gs.event_history if e.kind is EventKind.LEFT]
        assert left == [], left
        body = client.get("/vehicles", headers=auth).json()
        assert body["count"] == 2
