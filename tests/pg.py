"""A throwaway PostgreSQL server for the tests: ``initdb`` in a temporary folder, listening on
127.0.0.1 only, with a random password, gone when stopped.

Used two ways:

- by ``tests/api/conftest.py`` (a session fixture) when ``SWARMPLAN_TEST_POSTGRES_URL`` is unset
  and ``initdb`` is on PATH;
- by ``.ci/run``: ``python -m tests.pg start DIR`` starts one in DIR (a new folder; under root
  its parent must be traversable by the server's user, as /tmp is) and prints its URL (export
  it as ``SWARMPLAN_TEST_POSTGRES_URL``); ``python -m tests.pg stop DIR`` stops it and removes
  DIR.

The server trades durability for speed (``fsync=off``): it holds test data only. ``initdb``
refuses to run as root, so under root the server runs as the ``postgres`` user (or ``nobody``).
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

__all__ = ["PostgresUnavailable", "ThrowawayPostgres", "create_database", "drop_database"]

#: every wait on the server is bounded (a loaded 2-core machine starts it in ~2-10 s)
START_TIMEOUT_S = 90
STOP_TIMEOUT_S = 30
CONNECT_TIMEOUT_S = 10


class PostgresUnavailable(RuntimeError):
    """No PostgreSQL server can be started here (no ``initdb``, or it failed: see the message)."""


def _tool(name: str) -> str:
    """``initdb`` or ``pg_ctl``: on PATH, else from Debian's /usr/lib/postgresql/VERSION/bin
    (the newest), where the ``postgresql`` package puts them off PATH."""
    found = shutil.which(name)
    if found:
        return found
    versions = sorted(
        Path("/usr/lib/postgresql").glob(f"*/bin/{name}"),
        key=lambda p: int(p.parent.parent.name) if p.parent.parent.name.isdigit() else 0,
    )
    if versions:
        return str(versions[-1])
    raise PostgresUnavailable(f"{name} is not on PATH (install PostgreSQL 15)")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _server_user() -> str | None:
    """The user the server runs as: None (this one) unless we are root."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            continue
    raise PostgresUnavailable("running as root and no 'postgres' or 'nobody' user to run initdb")


class ThrowawayPostgres:
    """One PostgreSQL server in ``root`` (a new temporary folder when None).

    :attr:`admin_url` is a ``postgresql+psycopg://`` URL of its ``postgres`` database, as the
    superuser ``swarmplan``; :func:`create_database` makes a fresh database on it.
    """

    def __init__(self, root: Path | None = None) -> None:
        self._own_root = root is None  # a temporary folder made by start()
        self.root = Path(root) if root else Path(tempfile.gettempdir()) / "swarmplan-pg-unset"
        self.user = _server_user()
        self.password = secrets.token_hex(16)
        self.port = 0

    # -- paths and commands
    def _run(self, *args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
        cmd = list(args)
        if self.user is not None:
            pw = pwd.getpwnam(self.user)  # its own group by number ('nobody' has 'nogroup')
            cmd = [
                "setpriv",
                f"--reuid={pw.pw_uid}",
                f"--regid={pw.pw_gid}",
                "--clear-groups",
                *cmd,
            ]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def log(self) -> Path:
        return self.root / "server.log"

    @property
    def admin_url(self) -> str:
        return f"postgresql+psycopg://swarmplan:{self.password}@127.0.0.1:{self.port}/postgres"

    def start(self) -> ThrowawayPostgres:
        """Make the cluster and start the server (:class:`PostgresUnavailable` when it cannot;
        then nothing is left behind)."""
        initdb, pg_ctl = _tool("initdb"), _tool("pg_ctl")
        if self._own_root:
            self.root = Path(tempfile.mkdtemp(prefix="swarmplan-pg-"))
        else:
            self.root.mkdir(parents=True, exist_ok=True)
        try:
            return self._start(initdb, pg_ctl)
        except BaseException:
            self.stop()
            raise

    def _start(self, initdb: str, pg_ctl: str) -> ThrowawayPostgres:
        pwfile = self.root / "pw"
        pwfile.write_text(self.password + "\n")
        if self.user is not None:
            pw = pwd.getpwnam(self.user)
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            os.chown(pwfile, pw.pw_uid, pw.pw_gid)
        pwfile.chmod(0o600)
        r = self._run(
            initdb,
            "-D",
            str(self.data),
            "-U",
            "swarmplan",
            f"--pwfile={pwfile}",
            "--auth=scram-sha-256",
            "-E",
            "UTF8",
            "--locale=C",
            "--no-sync",
            timeout_s=START_TIMEOUT_S,
        )
        pwfile.unlink()
        if r.returncode != 0:
            raise PostgresUnavailable(f"initdb failed: {(r.stderr or r.stdout).strip()[-500:]}")
        last = ""
        for _ in range(3):  # a port picked free may be taken before the server binds it
            self.port = _free_port()
            opts = (
                f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.root} "
                "-c fsync=off -c synchronous_commit=off -c full_page_writes=off "
                "-c max_connections=300 -c timezone=UTC"
            )
            r = self._run(
                pg_ctl,
                "-D",
                str(self.data),
                "-l",
                str(self.log),
                "-o",
                opts,
                "-w",
                "-t",
                str(START_TIMEOUT_S),
                "start",
                timeout_s=START_TIMEOUT_S + 10,
            )
            if r.returncode == 0:
                return self
            last = self.log.read_text()[-500:] if self.log.exists() else r.stderr
        raise PostgresUnavailable(f"pg_ctl start failed: {last.strip()}")

    def stop(self) -> None:
        """Stop the server (immediate: its data is thrown away) and remove its folder."""
        if self._own_root and self.root.name == "swarmplan-pg-unset":
            return  # never started
        if self.data.exists():
            self._run(
                _tool("pg_ctl"),
                "-D",
                str(self.data),
                "-m",
                "immediate",
                "-w",
                "-t",
                str(STOP_TIMEOUT_S),
                "stop",
                timeout_s=STOP_TIMEOUT_S + 10,
            )
        shutil.rmtree(self.root, ignore_errors=True)


def _admin_connect(admin_url: str):  # -> psycopg.Connection
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(admin_url)
    return psycopg.connect(
        host=u.host,
        port=u.port,
        user=u.username,
        password=u.password,
        dbname=u.database or "postgres",
        connect_timeout=CONNECT_TIMEOUT_S,
        autocommit=True,
    )


def create_database(admin_url: str, name: str | None = None) -> str:
    """A new empty database on the server of ``admin_url``; returns its URL."""
    from sqlalchemy.engine import make_url

    name = name or f"t_{uuid.uuid4().hex[:16]}"
    with _admin_connect(admin_url) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return make_url(admin_url).set(database=name).render_as_string(hide_password=False)


def drop_database(admin_url: str, url: str) -> None:
    """Drop the database of ``url`` (its leftover connections are closed first)."""
    from sqlalchemy.engine import make_url

    name = make_url(url).database
    with _admin_connect(admin_url) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def _main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("start", "stop"):
        print("usage: python -m tests.pg start|stop DIR", file=sys.stderr)
        return 2
    root = Path(argv[1])
    if argv[0] == "start":
        t0 = time.monotonic()
        try:
            pg = ThrowawayPostgres(root).start()
        except PostgresUnavailable as err:
            print(f"tests.pg: {err}", file=sys.stderr)
            return 1
        print(pg.admin_url)
        print(f"tests.pg: PostgreSQL up in {time.monotonic() - t0:.1f} s", file=sys.stderr)
        return 0
    pg = ThrowawayPostgres(root)
    pg.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
