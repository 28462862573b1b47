"""A hostile sender: garbage UDP datagrams at a fixed rate, from its own process.

Used by ``bench api`` (10,000 datagrams/s for 30 s during a flying mission) and by the flood
test of the link. The datagrams are random bytes from one seeded generator, salted with MAVLink
start markers (0xFD, 0xFE) so that a receiver must look at frame headers, not just skip them;
they come from ``--senders`` sockets (addresses). The rate is paced on the monotonic clock in
batches of 1 ms; the count actually sent is printed as JSON at the end::

    python -m benchmarks.garbage --port 14550 --rate 10000 --seconds 30
    {"sent": 300000, "seconds": 30.0, "rate_per_s": 10000.0}
"""

from __future__ import annotations

import argparse
import json
import socket
import time

import numpy as np

__all__ = ["garbage_pool", "flood", "main"]


def garbage_pool(*, n: int, size: int, seed: int) -> list[bytes]:
    """``n`` random datagrams of ``size`` bytes, every 64th byte a MAVLink start marker."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        b = rng.integers(0, 256, size=size, dtype=np.uint8)
        b[::64] = rng.choice(np.array([0xFD, 0xFE], dtype=np.uint8), size=len(b[::64]))
        out.append(b.tobytes())
    return out


def flood(
    *,
    host: str,
    port: int,
    rate_per_s: float,
    seconds: float,
    size: int = 256,
    senders: int = 4,
    seed: int = 0,
) -> int:
    """Send garbage to ``host:port`` at ``rate_per_s`` for ``seconds``; returns the count sent."""
    pool = garbage_pool(n=256, size=size, seed=seed)
    socks = []
    for _ in range(senders):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        socks.append(s)
    dest = (host, port)
    sent = 0
    t0 = time.monotonic()
    end = t0 + seconds
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = int((now - t0) * rate_per_s)
            while sent < due:
                try:
                    socks[sent % senders].sendto(pool[sent % len(pool)], dest)
                except (BlockingIOError, ConnectionRefusedError):
                    pass
                sent += 1
            time.sleep(0.001)
    finally:
        for s in socks:
            s.close()
    return sent


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="send garbage UDP datagrams at a fixed rate")
    p.add_argument("--host", default="127.0.0.1", help="receiver address (default 127.0.0.1)")
    p.add_argument("--port", type=int, required=True, help="receiver UDP port")
    p.add_argument("--rate", type=float, default=10_000.0, help="datagrams per second")
    p.add_argument("--seconds", type=float, default=30.0, help="how long")
    p.add_argument("--size", type=int, default=256, help="bytes per datagram")
    p.add_argument("--senders", type=int, default=4, help="sending sockets (addresses)")
    p.add_argument("--seed", type=int, default=0, help="seed of the garbage")
    a = p.parse_args(argv)
    t0 = time.monotonic()
    n = flood(
        host=a.host,
        port=a.port,
        rate_per_s=a.rate,
        seconds=a.seconds,
        size=a.size,
        senders=a.senders,
        seed=a.seed,
    )
    dt = time.monotonic() - t0
    print(json.dumps({"sent": n, "seconds": round(dt, 3), "rate_per_s": round(n / dt, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
