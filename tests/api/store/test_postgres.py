"""The store on both databases (every test here runs on SQLite and on PostgreSQL, see
``conftest.py``): one service per database, a restart reads everything back, concurrent
creates with one Idempotency-Key store one mission, lists page newest first on their indexes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import inspect
from sqlalchemy.exc import IntegrityError
from sqlmodel import Session, func, select

from api.fleet.interface import NullFleet
from api.main import create_app
from api.store import crud
from api.store.db import DatabaseInUse, init_db, make_engine
from api.store.models import EventRecord, IdempotencyRecord, Mission, PlanRecord, utcnow

#: every wait below is bounded; these hold on a loaded 2-core machine
HOLDER_START_S = 60.0
RELEASE_S = 20.0


@pytest.fixture
def engine(database_url):
    e = make_engine(database_url)
    init_db(e)
    yield e
    e.dispose()


def _mission(h: str = "h1", **kw) -> Mission:
    return Mission(
        planner="test-hover",
        request={"_hash": h},
        scenario={},
        origin_lat=25.3,
        origin_lon=51.5,
        **kw,
    )


def _counts(engine) -> tuple[int, int, int, int]:
    with Session(engine) as s:
        return tuple(  # type: ignore[return-value]
            int(s.exec(select(func.count()).select_from(t)).one())
            for t in (Mission, PlanRecord, EventRecord, IdempotencyRecord)
        )


def _store(engine, *, key: str | None, h: str = "h1", fn=crud.create_mission_once):
    with Session(engine) as s:
        return fn(
            session=s,
            mission=_mission(h),
            plan={"uavs": []},
            roster={1: 0},
            idempotency_key=key,
            reason="test",
        )


# -- one service per database


def test_a_second_service_on_the_database_is_refused(settings_factory, auth, db_backend):
    settings = settings_factory()
    with TestClient(create_app(settings, fleet_factory=lambda s: NullFleet())) as first:
        r = first.post("/missions", json={"start": False, "planner": "test-hover"}, headers=auth)
        assert r.status_code == 201, r.text
        second = create_app(settings_factory(), fleet_factory=lambda s: NullFleet())
        with pytest.raises(DatabaseInUse) as err:
            with TestClient(second):
                pass
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith("SWARMPLAN_DATABASE_URL: ")
        assert f"pid {os.getpid()} on " in msg, msg  # it names the owner
        if db_backend == "postgresql":  # the URL is shown without its password
            from sqlalchemy.engine import make_url

            password = make_url(settings.database_url).password
            assert password and password not in msg and "***" in msg
        # the first service is untouched and goes on working
        assert first.get("/missions", headers=auth).json()["count"] == 1
        r = first.post("/missions", json={"start": False, "planner": "test-hover"}, headers=auth)
        assert r.status_code == 201, r.text
    # once the first has stopped, a new one starts and finds both missions
    with TestClient(create_app(settings_factory(), fleet_factory=lambda s: NullFleet())) as third:
        assert third.get("/missions", headers=auth).json()["count"] == 2


_HOLDER = """
import sys, time
from api.store.db import init_db, make_engine
engine = make_engine(sys.argv[1])
init_db(engine)
print("locked", flush=True)
time.sleep(120)
"""


def test_a_killed_service_leaves_no_stale_lock(database_url):
    """kill -9 of the holder releases the lock at once (the server drops its connection, the
    kernel its file lock): a restart never waits for, or trips over, a dead owner."""
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, database_url],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=os.getcwd(),
    )
    try:
        assert holder.stdout is not None
        got: list[str] = []
        reader = threading.Thread(target=lambda: got.append(holder.stdout.readline()))
        reader.start()
        reader.join(HOLDER_START_S)
        assert got and got[0].strip() == "locked", f"holder did not start: {got}"
        e = make_engine(database_url)
        try:
            with pytest.raises(DatabaseInUse, match=f"pid {holder.pid} on "):
                init_db(e)
            holder.send_signal(signal.SIGKILL)
            holder.wait(timeout=10)
            deadline = time.monotonic() + RELEASE_S
            while True:
                try:
                    init_db(e)
                    break
                except DatabaseInUse:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            with Session(e) as s:  # the lock's row now names this process
                assert s.exec(select(func.count()).select_from(Mission)).one() == 0
        finally:
            e.dispose()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(timeout=10)


def test_a_disposed_engine_gives_the_lock_back(database_url):
    a, b = make_engine(database_url), make_engine(database_url)
    init_db(a)
    with pytest.raises(DatabaseInUse):
        init_db(b)
    a.dispose()
    init_db(b)  # at once: no wait, no retry
    b.dispose()


# -- restart


def test_a_restart_reads_missions_plans_events_and_keys_back(settings_factory, auth):
    body = {"start": False, "planner": "test-hover", "name": "restart"}
    key = {**auth, "Idempotency-Key": "restart-1"}
    with TestClient(create_app(settings_factory(), fleet_factory=lambda s: NullFleet())) as c:
        r = c.post("/missions", json=body, headers=key)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        before = c.get(f"/missions/{mid}", headers=auth).json()
        plan = c.get(f"/missions/{mid}/plan", headers=auth).json()
    with TestClient(create_app(settings_factory(), fleet_factory=lambda s: NullFleet())) as c:
        after = c.get(f"/missions/{mid}", headers=auth).json()
        assert after["created_at"] == before["created_at"]  # the same instant, zone and all
        assert [e["id"] for e in after["events"]] == [e["id"] for e in before["events"]]
        assert after["uavs"] == before["uavs"] and after["visits"] == before["visits"]
        assert c.get(f"/missions/{mid}/plan", headers=auth).json() == plan
        again = c.post("/missions", json=body, headers=key)  # the key outlives the restart
        assert again.status_code == 200 and again.json()["id"] == mid
        assert again.headers["idempotent-replayed"] == "true"
        assert c.get("/missions", headers=auth).json()["count"] == 1


def test_an_older_database_gets_the_new_indexes(database_url):
    """A database made before the indexes existed: init_db adds them, keeping the rows."""
    e = make_engine(database_url)
    init_db(e)
    with Session(e) as s:
        s.add(_mission())
        s.commit()
    with e.begin() as conn:
        for name in ("ix_mission_created_at_id", "ix_eventrecord_mission_id_id"):
            conn.exec_driver_sql(f"DROP INDEX {name}")
    e.dispose()
    e = make_engine(database_url)
    try:
        init_db(e)
        names = {ix["name"] for ix in inspect(e).get_indexes("mission")}
        assert {"ix_mission_created_at_id", "ix_mission_state_created_at_id"} <= names
        assert "ix_eventrecord_mission_id_id" in {
            ix["name"] for ix in inspect(e).get_indexes("eventrecord")
        }
        assert _counts(e)[0] == 1
    finally:
        e.dispose()


# -- one Idempotency-Key, concurrent requests


def test_the_key_race_loser_gets_the_winners_mission(engine):
    """Deterministic race: the winner has written its key but not committed when the loser looks
    it up (and finds nothing); the loser's insert waits on the key, fails on it once the winner
    commits, and returns the winner's mission, storing nothing of its own."""
    winner = Session(engine)
    won = _mission("h1")
    won_id = won.id
    winner.add(IdempotencyRecord(key="k", request_hash="h1", mission_id=won.id))
    winner.add(won)
    winner.flush()  # holds the key (PostgreSQL: the row; SQLite: the write lock)
    out: list[object] = []
    loser = threading.Thread(target=lambda: out.append(_store(engine, key="k")))
    loser.start()
    time.sleep(0.5)
    assert loser.is_alive(), out  # waiting on the winner's key
    winner.commit()
    winner.close()
    loser.join(30)
    assert not loser.is_alive()
    (result,) = out
    assert isinstance(result, tuple)
    mission, created = result
    assert (mission.id, created) == (won_id, False)
    assert _counts(engine) == (1, 0, 0, 1)  # no orphan mission, plan or event of the loser


def test_concurrent_creates_with_one_key_store_one_mission(engine):
    n = 8
    barrier = threading.Barrier(n)
    results: list[tuple[Mission, bool]] = []
    errors: list[BaseException] = []

    def one() -> None:
        try:
            barrier.wait(10)
            results.append(_store(engine, key="same"))
        except BaseException as err:  # noqa: BLE001 - reported below
            errors.append(err)

    threads = [threading.Thread(target=one) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    assert len(results) == n
    assert sum(created for _, created in results) == 1
    assert len({m.id for m, _ in results}) == 1
    assert _counts(engine) == (1, 1, 1, 1)


def test_a_key_with_another_body_is_refused_and_stores_nothing(engine):
    mission, created = _store(engine, key="k2", h="body-a")
    assert created
    with pytest.raises(crud.IdempotencyKeyReused, match="k2") as err:
        _store(engine, key="k2", h="body-b")
    assert err.value.mission_id == mission.id
    assert _counts(engine) == (1, 1, 1, 1)


def test_save_new_mission_on_a_taken_key_stores_nothing(engine):
    _store(engine, key="k3", fn=crud.save_new_mission)
    with pytest.raises(IntegrityError):
        _store(engine, key="k3", fn=crud.save_new_mission)
    assert _counts(engine) == (1, 1, 1, 1)


def test_concurrent_posts_with_one_key_one_201(client, auth):
    """Through the app: one 201; the others replays (200) or 409 (the winner still planning);
    never a 5xx; one mission stored."""
    n = 6
    barrier = threading.Barrier(n)
    statuses: list[int] = []
    ids: set[str] = set()
    body = {"start": False, "planner": "test-hover", "name": "race"}

    def post() -> None:
        barrier.wait(10)
        r = client.post("/missions", json=body, headers={**auth, "Idempotency-Key": "race-1"})
        statuses.append(r.status_code)
        if r.status_code in (200, 201):
            ids.add(r.json()["id"])

    threads = [threading.Thread(target=post) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert len(statuses) == n
    assert statuses.count(201) == 1, statuses
    assert set(statuses) <= {200, 201, 409}, statuses
    assert len(ids) == 1
    assert client.get("/missions", headers=auth).json()["count"] == 1


# -- lists


def test_lists_page_newest_first_without_overlap(engine):
    t0 = utcnow()
    with Session(engine) as s:
        for i in range(7):
            # two share each instant: the id breaks the tie, the same way on every page
            s.add(_mission(name=f"m{i}", created_at=t0 + timedelta(seconds=i // 2)))
        s.add(_mission(name="done", state="completed", created_at=t0 + timedelta(seconds=9)))
        s.commit()
    with Session(engine) as s:
        pages = [crud.list_missions(s, limit=3, offset=o) for o in (0, 3, 6)]
        flat = [m for page in pages for m in page]
        assert [len(p) for p in pages] == [3, 3, 2]
        assert len({m.id for m in flat}) == 8  # no overlap, nothing skipped
        keys = [(m.created_at, m.id) for m in flat]
        assert keys == sorted(keys, reverse=True)
        assert flat[0].name == "done"
        assert [m.name for m in crud.list_missions(s, limit=10, offset=0, state="completed")] == [
            "done"
        ]
        assert crud.count_missions(session=s, state="planned") == 7
        # the old keyword call still works
        assert len(crud.list_missions(session=s, offset=0, limit=100)) == 8
        # a value no row can hold is no row (PostgreSQL text cannot hold NUL)
        assert crud.list_missions(s, limit=5, offset=0, state="a\x00b") == []
        assert crud.get_mission(session=s, mission_id="a\x00") is None


@pytest.mark.parametrize("state", [None, "planned"])
def test_the_list_query_is_served_by_an_index(engine, db_backend, state):
    """The page comes off the index in order: no scan of every row, no sort."""
    with Session(engine) as s:
        for _ in range(30):
            s.add(_mission())
        s.commit()
    q = crud.list_missions_query(limit=5, offset=5, state=state)
    sql = str(q.compile(dialect=engine.dialect, compile_kwargs={"literal_binds": True}))
    with engine.connect() as conn:
        if db_backend == "postgresql":
            # 30 rows fit one page, where a scan is cheapest: make the planner show whether the
            # index can give this order at all (without one it still scans and sorts)
            conn.exec_driver_sql("SET enable_seqscan = off")
            plan = "\n".join(str(r[0]) for r in conn.exec_driver_sql(f"EXPLAIN {sql}"))
        else:
            plan = "\n".join(str(r[-1]) for r in conn.exec_driver_sql(f"EXPLAIN QUERY PLAN {sql}"))
    index = "ix_mission_created_at_id" if state is None else "ix_mission_state_created_at_id"
    assert index in plan, plan
    assert "sort" not in plan.lower(), plan


def test_a_list_shows_every_update_of_a_mission(client, auth):
    """Lists build views from few columns and cache them by row version: an update shows at
    once, on the list and on the mission."""
    body = {"start": False, "planner": "test-hover"}
    ids = [client.post("/missions", json=body, headers=auth).json()["id"] for _ in range(3)]
    first = client.get("/missions", headers=auth).json()
    assert [m["id"] for m in first["data"]] == ids[::-1]
    assert {m["demand_satisfaction"] for m in first["data"]} == {0.0}
    engine = client.app.state.engine
    with Session(engine) as s:
        m = crud.get_mission(session=s, mission_id=ids[1])
        assert m is not None
        crud.update_mission(
            session=s,
            mission_id=ids[1],
            progress={**m.progress, "demand_satisfaction": 0.5},
            reason="half way",
        )
    for _ in range(2):  # the second read comes from the cache
        again = client.get("/missions", headers=auth).json()["data"]
        by_id = {m["id"]: m for m in again}
        assert by_id[ids[1]]["demand_satisfaction"] == 0.5
        assert by_id[ids[1]]["reason"] == "half way"
        assert by_id[ids[0]]["demand_satisfaction"] == 0.0
    assert client.get(f"/missions/{ids[1]}", headers=auth).json()["demand_satisfaction"] == 0.5
    page = client.get("/missions", params={"limit": 2, "offset": 1}, headers=auth).json()
    assert [m["id"] for m in page["data"]] == ids[1::-1] and page["count"] == 3


def test_times_read_back_as_stored_whatever_the_servers_zone(database_url, db_backend):
    """Times are stored without a zone; on PostgreSQL every session of the service runs in
    UTC, so a server (or database) set to another zone shifts nothing."""
    if db_backend == "postgresql":
        from sqlalchemy.engine import make_url

        admin = make_engine(database_url)
        with admin.begin() as conn:
            conn.exec_driver_sql(
                f"ALTER DATABASE \"{make_url(database_url).database}\" SET timezone = 'Asia/Tokyo'"
            )
        admin.dispose()
    e = make_engine(database_url)
    try:
        init_db(e)
        if db_backend == "postgresql":
            with e.connect() as conn:
                assert conn.exec_driver_sql("SHOW timezone").scalar() == "UTC"
        at = utcnow().replace(microsecond=0)
        m = _mission(created_at=at)
        mid = m.id
        with Session(e) as s:
            s.add(m)
            s.commit()
        with Session(e) as s:
            got = crud.get_mission(session=s, mission_id=mid)
            assert got is not None
            back = got.created_at
        assert (back if back.tzinfo else back.replace(tzinfo=at.tzinfo)) == at
    finally:
        e.dispose()
