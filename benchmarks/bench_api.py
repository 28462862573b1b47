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


@contextmanager
def _service(tmp: Path, *, heartbeat_timeout_s: float = 2.0):
    """``swarmplan serve`` in a subprocess; yields (base_url, mavlink_udp_port, pid)."""
    import httpx

    http_port, mav_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    env = {
        **os.environ,
        "SWARMPLAN_API_KEYS": _KEY,
        "SWARMPLAN_PLANNER": "greedy",
        "SWARMPLAN_HEARTBEAT_TIMEOUT_S": str(heartbeat_timeout_s),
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

        def up() -> bool:
            if proc.poll() is not None:
                raise RuntimeError(f"bench api: the service exited with {proc.returncode}")
            try:
                return httpx.get(f"{base}/health", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        _wait(up, 60, "the service to start", 0.2)
        yield base, mav_port, proc.pid
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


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


def bench_rest(base: str, *, clients: int, requests: int) -> dict[str, Any]:
    import asyncio
    from urllib.parse import urlsplit

    import httpx

    u = urlsplit(base)
    r = httpx.post(
        f"{base}/missions",
        json={"start": False, "n_vehicles": 4, "planner": "greedy"},
        headers=_AUTH,
        timeout=30,
    )
    r.raise_for_status()
    mid = r.json()["id"]
    post_body = json.dumps({"start": False, "n_vehicles": 4, "planner": "greedy"}).encode()
    routes = [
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

    async def main() -> dict[str, Any]:
        lat: dict[str, list[float]] = {}
        errors = 0
        counter = iter(range(requests))

        async def client() -> None:
            nonlocal errors
            conn = _Conn(u.hostname or "127.0.0.1", u.port or 80)
            try:
                for k in counter:
                    method, path = routes[k % len(routes)]
                    t0 = time.perf_counter()
                    try:
                        if method == "POST":
                            status = await conn.request("POST", path, post_body, _AUTH)
                        else:
                            status = await conn.request("GET", path)
                    except (OSError, asyncio.IncompleteReadError, TimeoutError, ValueError):
                        errors += 1  # counted, not fatal; the next request reconnects
                        await conn.close()
                        continue
                    dt = (time.perf_counter() - t0) * 1000
                    if status >= 400:
                        errors += 1
                    key = f"{method} {path.split('?')[0].replace(mid, '{id}')}"
                    lat.setdefault(key, []).append(dt)
            finally:
                await conn.close()

        t0 = time.perf_counter()
        await asyncio.gather(*(client() for _ in range(clients)))
        wall = time.perf_counter() - t0
        every = [x for v in lat.values() for x in v]
        return {
            "clients": clients,
            "requests": len(every),
            "errors": errors,
            "requests_per_s": round(len(every) / wall, 1),
            "p50_ms": round(_percentile(every, 50), 2),
            "p99_ms": round(_percentile(every, 99), 2),
            "max_ms": round(max(every), 2),
            "by_route_p50_p99_ms": {
                k: [round(_percentile(v, 50), 2), round(_percentile(v, 99), 2)]
                for k, v in sorted(lat.items())
            },
        }

    return asyncio.run(main())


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
            lambda: httpx.get(f"{base}/health", timeout=5).json()["vehicles"] >= vehicles,
            30,
            f"{vehicles} vehicles",
        )
        time.sleep(1.0)

        def counts() -> tuple[int, int, int]:
            vs = httpx.get(f"{base}/vehicles", timeout=10).json()["data"]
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
        _wait(
            lambda: httpx.get(f"{base}/health", timeout=5).json()["vehicles"] >= 4, 30, "4 vehicles"
        )
        r = httpx.post(f"{base}/missions", json={"planner": "greedy"}, headers=_AUTH, timeout=30)
        r.raise_for_status()
        mid = r.json()["id"]

        def mission() -> dict[str, Any]:
            return httpx.get(f"{base}/missions/{mid}", timeout=10).json()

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


def run_benchmark(
    *,
    clients: int = 50,
    requests: int = 2000,
    vehicles: int = 100,
    telemetry_hz: float = 10.0,
    duration_s: float = 5.0,
    heartbeat_timeout_s: float = 2.0,
) -> dict[str, Any]:
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="swarmplan-bench-api-") as tmp:
        with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, _port, _pid):
            rest = bench_rest(base, clients=clients, requests=requests)
        with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, port, pid):
            ingest = bench_ingest(
                base, port, pid, vehicles=vehicles, telemetry_hz=telemetry_hz, duration_s=duration_s
            )
        with _service(Path(tmp), heartbeat_timeout_s=heartbeat_timeout_s) as (base, port, _pid):
            loss = bench_loss(base, port, heartbeat_timeout_s=heartbeat_timeout_s)
    return {
        "rest_p50_ms": rest["p50_ms"],
        "rest_p99_ms": rest["p99_ms"],
        "ingest_cpu_fraction_one_core": ingest["cpu_fraction_one_core"],
        "ingest_dropped": ingest["dropped"],
        "loss_to_upload_s": loss["mean_loss_to_upload_s"],
        "rest": rest,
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
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
