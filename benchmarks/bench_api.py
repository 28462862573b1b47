"""``swarmplan bench api``: the control center under load, on loopback.

The service runs as its own process (``swarmplan serve``), so that the clients and the emulator
of the benchmark do not share its interpreter; three measurements:

* ``rest``: ``--clients`` concurrent HTTP clients (default 50) send ``--requests`` requests, a
  mix of ``GET /health``, ``GET /vehicles``, ``GET /missions``, ``GET /missions/{id}`` and one
  ``POST /missions`` (plan only) in ten; p50/p99/max latency in ms and requests per second. The
  clients speak HTTP/1.1 keep-alive on bare asyncio streams (:class:`_Conn`): with httpx the
  client library, not the server, was the bottleneck.
* ``ingest``: ``--vehicles`` emulated vehicles (default 100) send telemetry at ``--telemetry-hz``
  (default 10) to the service for ``--duration-s``; the service's CPU time over wall time
  (``cpu_fraction_one_core``, from ``/proc``), messages per second it took in, and messages
  dropped (sent by the emulator but never counted by the service, and gaps in sequence numbers).
* ``loss_to_upload``: 4 vehicles fly a mission; one is killed (its link goes silent); the time
  from the kill to the new missions being uploaded to the others, as the sum of the heartbeat
  timeout the service waits and its own reaction (replan + upload), for two losses.
* ``rest_vs_bare``: the ``rest`` load against a bare FastAPI app with routes of the same shape
  (:mod:`benchmarks.bare_api`: same paths, bearer check and the service's own answer bodies,
  from memory), in the same run: ``--rounds`` (default 3) rounds alternating service and bare
  app, both up throughout; the median service round's requests per second over the median bare
  round's (target >= 0.5), with every round's figures beside it. The mix posts one scenario
  again and again, which the service's plan memo answers after the first plan;
  ``--fresh-plans`` gives each POST a scenario of its own, so that every POST plans.
* ``under_load``: ``--load-vehicles`` emulated vehicles (default 100, in their own process) on
  the link, a mission flying the first 60 of them (the scenario caps UAVs at 64, spares included), and ``--load-clients``
  (default 200) concurrent HTTP clients reading for ``--load-s`` seconds while it flies:
  ``false_link_losses_under_load`` counts the vehicles the service declared lost (none is
  killed, so every one is false), then whether the mission completed and its satisfaction.
* ``garbage``: 4 vehicles fly a mission while another process sends ``--garbage-rate``
  (default 10,000) random datagrams a second to the link for ``--garbage-s`` (default 30):
  ``garbage_false_left_events`` and whether the mission completed.

Over ~500 lines, one job: the six measurements share the service process they start, its
loopback clients and the emulator launchers; each measurement is one function of ~50-100 lines.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

__all__ = ["register", "run_benchmark"]

_KEY = "bench-api-key-0123456789"
_AUTH = {"Authorization": f"Bearer {_KEY}"}
_AUTH_JSON = {**_AUTH, "Content-Type": "application/json"}


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(pred: Any, timeout_s: float, what: str, period_s: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise TimeoutError(f"bench api: timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


def _wait_served(proc: subprocess.Popen[bytes], base: str, what: str, timeout_s: float) -> None:
    """Wait until the process ``proc`` answers ``GET base/health`` (it exiting is an error)."""
    import httpx

    def up() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"bench api: {what} exited with {proc.returncode}")
        try:
            return httpx.get(f"{base}/health", headers=_AUTH, timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    _wait(up, timeout_s, f"{what} to start", 0.2)


@contextmanager
def _service(
    tmp: Path,
    *,
    heartbeat_timeout_s: float = 2.0,
    env_extra: dict[str, str] | None = None,
    start_timeout_s: float = 60.0,
):
    """``swarmplan serve`` in a subprocess; yields (base_url, mavlink_udp_port, pid)."""

    http_port, mav_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    env = {
        **os.environ,
        "SWARMPLAN_API_KEYS": _KEY,
        "SWARMPLAN_PLANNER": "greedy",
        "SWARMPLAN_HEARTBEAT_TIMEOUT_S": str(heartbeat_timeout_s),
        **(env_extra or {}),
    }
    db = tmp / f"bench-{http_port}.db"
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
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{http_port}"
    try:
        _wait_served(proc, base, "the service", start_timeout_s)
        yield base, mav_port, proc.pid
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _healthy(base: str) -> int:
    """Vehicles with a healthy heartbeat, by ``/health``."""
    import httpx

    return int(httpx.get(f"{base}/health", headers=_AUTH, timeout=10).json()["vehicles"])


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    k = min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))
    return xs[k]


class _Conn:
    """A minimal HTTP/1.1 keep-alive client on asyncio streams. httpx's pool becomes the
    bottleneck with 50 connections in one process (the server then idles at half a core), so
    the latency measured here is the server's, not the client library's."""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.reader: Any = None
        self.writer: Any = None

    async def request(
        self, method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None
    ) -> int:
        import asyncio

        if self.writer is None:
            self.reader, self.writer = await asyncio.wait_for(
                asyncio.open_connection(self.host, self.port), 10
            )
        head = [
            f"{method} {path} HTTP/1.1",
            f"Host: {self.host}:{self.port}",
            f"Content-Length: {len(body)}",
        ]
        if body:
            head.append("Content-Type: application/json")
        head += [f"{k}: {v}" for k, v in (headers or {}).items()]
        self.writer.write(("\r\n".join(head) + "\r\n\r\n").encode() + body)
        await self.writer.drain()
        raw = await asyncio.wait_for(self.reader.readuntil(b"\r\n\r\n"), 30)
        lines = raw.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        length = 0
        close = False
        for line in lines[1:]:
            k, _, v = line.partition(":")
            if k.lower() == "content-length":
                length = int(v)
            elif k.lower() == "connection" and v.strip().lower() == "close":
                close = True
        if length:
            await asyncio.wait_for(self.reader.readexactly(length), 30)
        if close:
            await self.close()
        return status

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _routes(mid: str) -> list[tuple[str, str]]:
    return [
        ("GET", "/health"),
        ("GET", "/vehicles"),
        ("GET", "/missions?limit=20"),
        ("GET", f"/missions/{mid}"),
        ("GET", "/health"),
        ("GET", f"/missions/{mid}"),
        ("GET", "/vehicles"),
        ("GET", "/missions?limit=20"),
        ("GET", f"/missions/{mid}"),
        ("POST", "/missions"),
    ]


_POST_BODY = json.dumps({"start": False, "n_vehicles": 4, "planner": "greedy"}).encode()


def _fresh_post_body(k: int) -> bytes:
    """The POST of the mix with a ``t_max_s`` of its own (200 s + k ms): a scenario the service
    has not planned before, so no plan comes from its memo (``--fresh-plans``)."""
    body = {"start": False, "n_vehicles": 4, "planner": "greedy", "t_max_s": 200.0 + k / 1000}
    return json.dumps(body).encode()


def _load(
    base: str,
    *,
    routes: list[tuple[str, str]],
    clients: int,
    requests: int | None = None,
    seconds: float | None = None,
    mid: str = "",
    post_body: Any = None,
) -> dict[str, Any]:
    """``clients`` concurrent keep-alive clients cycling through ``routes`` (with the key) until
    ``requests`` are done or ``seconds`` have passed; latency percentiles and throughput."""
    import asyncio
    from urllib.parse import urlsplit

    u = urlsplit(base)

    async def main() -> dict[str, Any]:
        lat: dict[str, list[float]] = {}
        errors = 0
        counter = iter(range(requests if requests is not None else 1 << 62))
        deadline = time.perf_counter() + seconds if seconds is not None else None

        async def client() -> None:
            nonlocal errors
            conn = _Conn(u.hostname or "127.0.0.1", u.port or 80)
            try:
                for k in counter:
                    if deadline is not None and time.perf_counter() > deadline:
                        break
                    method, path = routes[k % len(routes)]
                    t0 = time.perf_counter()
                    try:
                        body = b""
                        if method == "POST":
                            body = post_body(k) if post_body is not None else _POST_BODY
                        status = await conn.request(method, path, body, _AUTH)
                    except (OSError, asyncio.IncompleteReadError, TimeoutError, ValueError):
                        errors += 1  # counted, not fatal; the next request reconnects
                        await conn.close()
                        continue
                    dt = (time.perf_counter() - t0) * 1000
                    if status >= 400:
                        errors += 1
                    key = f"{method} {path.split('?')[0].replace(mid, '{id}') if mid else path}"
                    lat.setdefault(key, []).append(dt)
            finally:
                await conn.close()

        t0 = time.perf_counter()
        await asyncio.gather(*(client() for _ in range(clients)))
        wall = time.perf_counter() - t0
        every = [x for v in lat.values() for x in v] or [0.0]
        return {
            "clients": clients,
            "requests": sum(len(v) for v in lat.values()),
            "errors": errors,
            "wall_s": round(wall, 2),
            "requests_per_s": round(sum(len(v) for v in lat.values()) / wall, 1),
            "p50_ms": round(_percentile(every, 50), 2),
            "p99_ms": round(_percentile(every, 99), 2),
            "max_ms": round(max(every), 2),
            "by_route_p50_p99_ms": {
                k: [round(_percentile(v, 50), 2), round(_percentile(v, 99), 2)]
                for k, v in sorted(lat.items())
            },
        }

    return asyncio.run(main())


def capture_bodies(base: str) -> tuple[str, dict[str, Any]]:
    """One mission posted to the service, and the service's answer to each route of the mix
    (``"METHOD /path"`` -> JSON), for the bare app of :func:`bare_app`."""
    import httpx

    r = httpx.post(f"{base}/missions", content=_POST_BODY, headers=_AUTH_JSON, timeout=30)
    r.raise_for_status()
    mid = r.json()["id"]
    bodies: dict[str, Any] = {}
    for method, path in _routes(mid):
        key = f"{method} {path.split('?')[0].replace(mid, '{id}')}"
        if key in bodies or method != "GET":
            continue
        bodies[key] = httpx.get(f"{base}{path}", headers=_AUTH, timeout=30).json()
    bodies["POST /missions"] = r.json()
    return mid, bodies


@contextmanager
def bare_app(tmp: Path, bodies: dict[str, Any]):
    """:mod:`benchmarks.bare_api` answering ``bodies`` (its own uvicorn process); yields its
    base URL."""
    port = _free_port(socket.SOCK_STREAM)
    path = tmp / "bare-bodies.json"
    path.write_text(json.dumps(bodies))
    env = {**os.environ, "SWARMPLAN_BARE_BODIES": str(path), "SWARMPLAN_BARE_KEY": _KEY}
    cmd = [sys.executable, "-m", "uvicorn", "benchmarks.bare_api:app", "--port", str(port)]
    cmd += ["--log-level", "warning"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        _wait_served(proc, base, "the bare app", 30)
        yield base
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def bench_rest_vs_bare(
    tmp: Path, base: str, *, clients: int, requests: int, rounds: int, fresh_plans: bool = False
) -> dict[str, Any]:
    """The REST mix against the service and against the bare app in alternating rounds
    (service, bare, service, bare, ...), both processes up throughout, so that a drift of the
    machine's load falls on both alike; ``rest_vs_bare`` is the median service round's
    requests per second over the median bare round's. Every round's figure is reported. With
    ``fresh_plans`` every POST is a scenario of its own, which the service must plan."""
    post_body = _fresh_post_body if fresh_plans else None
    mid, bodies = capture_bodies(base)
    svc_rounds: list[dict[str, Any]] = []
    bare_rounds: list[dict[str, Any]] = []
    with bare_app(tmp, bodies) as bare_base:
        for _ in range(max(1, rounds)):
            svc_rounds.append(
                _load(
                    base,
                    routes=_routes(mid),
                    clients=clients,
                    requests=requests,
                    mid=mid,
                    post_body=post_body,
                )
            )
            bare_rounds.append(
                _load(bare_base, routes=_routes("m0"), clients=clients, requests=requests, mid="m0")
            )

    def median_round(rs: list[dict[str, Any]]) -> dict[str, Any]:
        return sorted(rs, key=lambda r: r["requests_per_s"])[(len(rs) - 1) // 2]

    rest, bare = median_round(svc_rounds), median_round(bare_rounds)
    return {
        "rest_vs_bare": round(rest["requests_per_s"] / bare["requests_per_s"], 3),
        "rest_vs_bare_by_round": [
            round(a["requests_per_s"] / b["requests_per_s"], 3)
            for a, b in zip(svc_rounds, bare_rounds, strict=True)
        ],
        "rest_fresh_plans": fresh_plans,
        "rest_requests_per_s_by_round": [r["requests_per_s"] for r in svc_rounds],
        "bare_requests_per_s_by_round": [r["requests_per_s"] for r in bare_rounds],
        "rest": rest,
        "bare": bare,
    }


def _emulator(
    n: int,
    *,
    gcs_port: int,
    telemetry_hz: float,
    speedup: float = 1.0,
    gcs_timeout_s: float | None = None,
) -> Any:
    try:
        from sim.emulator import EmulatorSwarm
    except ImportError:  # pragma: no cover
        from sim.emulator.swarm import EmulatorSwarm
    emu = EmulatorSwarm(
        n,
        base_port=0,
        gcs_port=gcs_port,
        telemetry_hz=telemetry_hz,
        speedup=speedup,
        gcs_timeout_s=gcs_timeout_s,
        recharge_s=None,
        home_lat_lon=(25.3, 51.5),
    )
    emu.start()
    return emu


def bench_ingest(
    base: str, mav_port: int, pid: int, *, vehicles: int, telemetry_hz: float, duration_s: float
) -> dict[str, Any]:
    import httpx

    emu = _emulator(vehicles, gcs_port=mav_port, telemetry_hz=telemetry_hz)
    try:
        _wait(
            lambda: _healthy(base) >= vehicles,
            30,
            f"{vehicles} vehicles",
        )
        time.sleep(1.0)

        def counts() -> tuple[int, int, int]:
            vs = httpx.get(f"{base}/vehicles", headers=_AUTH, timeout=10).json()["data"]
            sent = sum(s.counters.tx_packets for s in emu.states().values())
            return sum(v["msgs_received"] for v in vs), sum(v["msgs_lost"] for v in vs), sent

        rx0, lost0, tx0 = counts()
        cpu0, w0 = _cpu_s(pid), time.monotonic()
        time.sleep(duration_s)
        cpu1, w1 = _cpu_s(pid), time.monotonic()
        rx1, lost1, tx1 = counts()
    finally:
        emu.stop()
    wall = w1 - w0
    rx, sent = rx1 - rx0, tx1 - tx0
    return {
        "vehicles": vehicles,
        "telemetry_hz": telemetry_hz,
        "duration_s": round(wall, 2),
        "cpu_fraction_one_core": round((cpu1 - cpu0) / wall, 3),
        "msgs_per_s": round(rx / wall, 1),
        "sent_per_s": round(sent / wall, 1),
        "dropped": max(0, sent - rx),
        "dropped_fraction": round(max(0, sent - rx) / sent, 4) if sent else 0.0,
        "seq_gaps": lost1 - lost0,
    }


def bench_loss(
    base: str, mav_port: int, *, heartbeat_timeout_s: float, losses: int = 2
) -> dict[str, Any]:
    import httpx

    emu = _emulator(4, gcs_port=mav_port, telemetry_hz=10.0, speedup=5.0)
    try:
        _wait(lambda: _healthy(base) >= 4, 30, "4 vehicles")
        r = httpx.post(f"{base}/missions", json={"planner": "greedy"}, headers=_AUTH, timeout=30)
        r.raise_for_status()
        mid = r.json()["id"]

        def mission() -> dict[str, Any]:
            return httpx.get(f"{base}/missions/{mid}", headers=_AUTH, timeout=10).json()

        _wait(lambda: sum(u["visits"] for u in mission()["uavs"]) >= 2, 60, "the first visits")
        totals, reactions = [], []
        for _ in range(losses):
            m = mission()
            flying = [u["sysid"] for u in m["uavs"] if u["state"] == "flying"]
            if len(flying) < 2:
                break
            victim = flying[-1]
            last_id = max((e["id"] for e in m["events"]), default=0)
            t_kill = time.time()
            emu.kill(victim)

            def uploaded(victim: int = victim, last_id: int = last_id) -> dict[str, Any] | None:
                evs = [e for e in mission()["events"] if e["id"] > last_id]
                for k, e in enumerate(evs):
                    if e["kind"] == "replanned" and f"vehicle {victim} left" in e["reason"]:
                        return next(
                            (x for x in evs[k + 1 :] if x["kind"] in ("uploaded", "upload_failed")),
                            None,
                        )
                return None

            up = _wait(uploaded, 20, f"the new missions after vehicle {victim} was lost")
            at = datetime.fromisoformat(up["at"].replace("Z", "+00:00")).timestamp()
            totals.append(at - t_kill)
            reactions.append(float(up["data"]["latency_s"]))
        httpx.post(f"{base}/missions/{mid}/abort", headers=_AUTH, timeout=30)
    finally:
        emu.stop()
    return {
        "heartbeat_timeout_s": heartbeat_timeout_s,
        "samples": len(totals),
        "loss_to_upload_s": [round(x, 3) for x in totals],
        "detect_to_upload_s": [round(x, 3) for x in reactions],
        "mean_loss_to_upload_s": round(statistics.mean(totals), 3) if totals else None,
        "max_detect_to_upload_s": round(max(reactions), 3) if reactions else None,
    }


@contextmanager
def _emulator_process(n: int, *, gcs_port: int, telemetry_hz: float, speedup: float):
    """``swarmplan emulate`` with ``n`` vehicles in its own process (its heartbeats never wait
    for the benchmark's clients); yields the process."""
    cmd = [
        sys.executable,
        "-m",
        "api.cli",
        "emulate",
        "--vehicles",
        str(n),
        "--base-port",
        "0",
        "--gcs-port",
        str(gcs_port),
        "--home",
        "25.3,51.5",
        "--speedup",
        str(speedup),
        "--telemetry-hz",
        str(telemetry_hz),
        "--recharge-s",
        "-1",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _mission(base: str, mid: str) -> dict[str, Any]:
    import httpx

    return dict(httpx.get(f"{base}/missions/{mid}", headers=_AUTH, timeout=30).json())


def _lost_events(m: dict[str, Any]) -> list[dict[str, Any]]:
    """The mission's ``left`` events for a lost heartbeat (no vehicle is killed here: all false)."""
    return [
        e
        for e in m.get("events", [])
        if e.get("kind") == "left" and "heartbeat" in str(e.get("reason", ""))
    ]


def _fly_and_wait(
    base: str, *, n_vehicles: int, during: Any, end_timeout_s: float
) -> dict[str, Any]:
    """Start a mission of ``n_vehicles``, run ``during()`` once it flies, wait for its end."""
    import httpx

    body: dict[str, Any] = {"planner": "greedy", "n_vehicles": n_vehicles}
    if n_vehicles > 16:  # a free start cell for every UAV: a 10 x 10 grid over the same area
        body["grid"] = {"rows": 10, "cols": 10}
    r = httpx.post(f"{base}/missions", json=body, headers=_AUTH, timeout=120)
    if r.status_code != 201:
        raise RuntimeError(f"bench api: POST /missions answered {r.status_code}: {r.text[:300]}")
    mid = r.json()["id"]
    _wait(lambda: _mission(base, mid)["state"] != "planned", 60, "the mission to start")
    extra = during()
    done = ("completed", "incomplete", "failed", "aborted", "interrupted")
    try:
        m = _wait(
            lambda: (x := _mission(base, mid))["state"] in done and x,
            end_timeout_s,
            "the mission to end",
            0.5,
        )
    except TimeoutError:
        m = _mission(base, mid)
        httpx.post(f"{base}/missions/{mid}/abort", headers=_AUTH, timeout=30)
    return {
        "mission_state": m["state"],
        "mission_reason": m.get("reason", ""),
        "demand_satisfaction": m.get("demand_satisfaction"),
        "false_link_losses": len(_lost_events(m)),
        "replans": m.get("replans"),
        **extra,
    }


def bench_under_load(
    base: str,
    mav_port: int,
    *,
    vehicles: int,
    clients: int,
    load_s: float,
    telemetry_hz: float,
    speedup: float,
    end_timeout_s: float,
) -> dict[str, Any]:
    """``clients`` readers for ``load_s`` while a mission of min(vehicles, 60) flies."""
    with _emulator_process(vehicles, gcs_port=mav_port, telemetry_hz=telemetry_hz, speedup=speedup):
        _wait(lambda: _healthy(base) >= vehicles, 60, f"{vehicles} vehicles")
        routes = [("GET", "/vehicles"), ("GET", "/missions?limit=20"), ("GET", "/health")]

        def load() -> dict[str, Any]:
            out = _load(base, routes=routes, clients=clients, seconds=load_s)
            return {
                "load_requests_per_s": out["requests_per_s"],
                "load_p99_ms": out["p99_ms"],
                "load_errors": out["errors"],
                "healthy_after_load": _healthy(base),
            }

        res = _fly_and_wait(
            base, n_vehicles=min(vehicles, 60), during=load, end_timeout_s=end_timeout_s
        )
        res.update(_link_metrics(base))
    return {"vehicles": vehicles, "clients": clients, "load_s": load_s, **res}


def _link_metrics(base: str) -> dict[str, float]:
    """From ``/metrics``: datagrams the kernel dropped (the service read too slowly) and the
    link loop's worst lateness -- where a false loss came from."""
    import httpx
    from prometheus_client.parser import text_string_to_metric_families

    r = httpx.get(f"{base}/metrics", headers=_AUTH, timeout=30)
    out: dict[str, float] = {}
    if r.status_code != 200:  # a service without /metrics (an older commit)
        return out
    text = r.text
    for fam in text_string_to_metric_families(text):
        for smp in fam.samples:
            if (
                smp.name == "swarmplan_link_dropped_total"
                and smp.labels.get("reason") == "kernel_buffer"
            ):
                out["kernel_dropped"] = smp.value
            elif smp.name == "swarmplan_link_watch_lag_max_ms":
                out["link_watch_lag_max_ms"] = smp.value
            elif smp.name == "swarmplan_link_heartbeat_losses_total":
                out["link_heartbeat_losses"] = smp.value
            elif smp.name == "swarmplan_link_datagrams_total":
                out["link_datagrams"] = smp.value
    return out


def bench_garbage(
    base: str, mav_port: int, *, rate_per_s: float, seconds: float, end_timeout_s: float
) -> dict[str, Any]:
    """4 vehicles fly while :mod:`benchmarks.garbage` floods the link from another process."""
    import httpx

    emu = _emulator(4, gcs_port=mav_port, telemetry_hz=10.0, speedup=3.0)  # flies > 30 s
    try:
        _wait(lambda: _healthy(base) >= 4, 30, "4 vehicles")

        def flood() -> dict[str, Any]:
            cmd = [sys.executable, "-m", "benchmarks.garbage", "--port", str(mav_port)]
            cmd += ["--rate", str(rate_per_s), "--seconds", str(seconds)]
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60)
            sent = json.loads(out.stdout) if out.returncode == 0 else {"error": out.stderr[-300:]}
            metrics = httpx.get(f"{base}/metrics", headers=_AUTH, timeout=10)
            return {"garbage": sent, "metrics_status": metrics.status_code, **_link_metrics(base)}

        res = _fly_and_wait(base, n_vehicles=4, during=flood, end_timeout_s=end_timeout_s)
    finally:
        emu.stop()
    return {"rate_per_s": rate_per_s, "seconds": seconds, **res}


def run_benchmark(
    *,
    clients: int = 50,
    requests: int = 2000,
    vehicles: int = 100,
    telemetry_hz: float = 10.0,
    duration_s: float = 5.0,
    heartbeat_timeout_s: float = 2.0,
    load_vehicles: int = 100,
    load_clients: int = 200,
    load_s: float = 20.0,
    load_speedup: float = 5.0,
    garbage_rate: float = 10_000.0,
    garbage_s: float = 30.0,
    end_timeout_s: float = 240.0,
    only: str = "all",
    rounds: int = 3,
    fresh_plans: bool = False,
) -> dict[str, Any]:
    t0 = time.monotonic()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="swarmplan-bench-api-") as tmp:
        if only in ("all", "rest"):
            with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, _p, _pid):
                both = bench_rest_vs_bare(
                    Path(tmp),
                    base,
                    clients=clients,
                    requests=requests,
                    rounds=rounds,
                    fresh_plans=fresh_plans,
                )
            out["rest_p50_ms"] = both["rest"]["p50_ms"]
            out["rest_p99_ms"] = both["rest"]["p99_ms"]
            out.update(both)
        if only in ("all", "load"):
            big = {"SWARMPLAN_MAX_PLAN_SIZE": "10000000"}  # 100 cells x 24 slots x 64 UAVs
            with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s, env_extra=big) as (
                base,
                port,
                _p,
            ):
                load = bench_under_load(
                    base,
                    port,
                    vehicles=load_vehicles,
                    clients=load_clients,
                    load_s=load_s,
                    telemetry_hz=telemetry_hz,
                    speedup=load_speedup,
                    end_timeout_s=end_timeout_s,
                )
            # the mission's left events, or the link's own count where the service has one (a
            # mission that failed at once records no more left events); none is killed here
            out["false_link_losses_under_load"] = int(
                max(load["false_link_losses"], load.get("link_heartbeat_losses", 0))
            )
            out["under_load"] = load
        if only in ("all", "garbage"):
            with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, port, _p):
                garbage = bench_garbage(
                    base,
                    port,
                    rate_per_s=garbage_rate,
                    seconds=garbage_s,
                    end_timeout_s=end_timeout_s,
                )
            out["garbage_false_left_events"] = int(
                max(garbage["false_link_losses"], garbage.get("link_heartbeat_losses", 0))
            )
            out["garbage"] = garbage
        if only != "all":
            out["cpus"] = os.cpu_count()
            out["wall_s"] = round(time.monotonic() - t0, 1)
            return out
        with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, port, pid):
            ingest = bench_ingest(
                base, port, pid, vehicles=vehicles, telemetry_hz=telemetry_hz, duration_s=duration_s
            )
        with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, port, _pid):
            loss = bench_loss(base, port, heartbeat_timeout_s=heartbeat_timeout_s)
    return {
        **{k: v for k, v in out.items() if not isinstance(v, dict)},
        "ingest_cpu_fraction_one_core": ingest["cpu_fraction_one_core"],
        "ingest_dropped": ingest["dropped"],
        "loss_to_upload_s": loss["mean_loss_to_upload_s"],
        **{k: v for k, v in out.items() if isinstance(v, dict)},
        "ingest": ingest,
        "loss": loss,
        "cpus": os.cpu_count(),
        "wall_s": round(time.monotonic() - t0, 1),
    }


def _bench(args: argparse.Namespace) -> int:
    from sim.errors import SwarmplanError

    try:
        out = run_benchmark(
            clients=args.clients,
            requests=args.requests,
            vehicles=args.vehicles,
            telemetry_hz=args.telemetry_hz,
            duration_s=args.duration_s,
            heartbeat_timeout_s=args.heartbeat_timeout_s,
            load_vehicles=args.load_vehicles,
            load_clients=args.load_clients,
            load_s=args.load_s,
            load_speedup=args.load_speedup,
            garbage_rate=args.garbage_rate,
            garbage_s=args.garbage_s,
            end_timeout_s=args.end_timeout_s,
            only=args.only,
            rounds=args.rounds,
            fresh_plans=args.fresh_plans,
        )
    except (TimeoutError, RuntimeError, OSError) as err:
        raise SwarmplanError(str(err)) from None
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:30s} {v}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "api", help="control center: REST latency, telemetry ingest, loss-to-upload time"
    )
    p.add_argument("--clients", type=int, default=50, help="concurrent HTTP clients (default 50)")
    p.add_argument("--requests", type=int, default=2000, help="HTTP requests in all (default 2000)")
    p.add_argument(
        "--vehicles",
        type=int,
        default=100,
        help="emulated vehicles for the ingest test (default 100)",
    )
    p.add_argument(
        "--telemetry-hz", type=float, default=10.0, help="their telemetry rate (default 10)"
    )
    p.add_argument(
        "--duration-s", type=float, default=5.0, help="measured ingest time (default 5 s)"
    )
    p.add_argument(
        "--heartbeat-timeout-s",
        type=float,
        default=2.0,
        help="service heartbeat timeout (default 2 s; heartbeats come at 1 Hz)",
    )
    p.add_argument(
        "--load-vehicles", type=int, default=100, help="vehicles on the link under load (100)"
    )
    p.add_argument(
        "--load-clients", type=int, default=200, help="concurrent HTTP readers (default 200)"
    )
    p.add_argument("--load-s", type=float, default=20.0, help="how long they read (default 20 s)")
    p.add_argument(
        "--load-speedup", type=float, default=5.0, help="emulator speedup under load (default 5)"
    )
    p.add_argument(
        "--garbage-rate", type=float, default=10_000.0, help="garbage datagrams/s (default 10000)"
    )
    p.add_argument(
        "--garbage-s", type=float, default=30.0, help="how long the garbage comes (default 30 s)"
    )
    p.add_argument(
        "--end-timeout-s", type=float, default=240.0, help="bound on each mission (default 240 s)"
    )
    p.add_argument(
        "--only",
        default="all",
        choices=["all", "rest", "load", "garbage"],
        help="run one part only (rest includes rest_vs_bare)",
    )
    p.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="alternating service/bare rounds of the REST mix (default 3; the median counts)",
    )
    p.add_argument(
        "--fresh-plans",
        action="store_true",
        help="every POST of the REST mix a scenario of its own (no plan from the service's memo)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
