"""The read cache of public views (api.store.read_cache): a write is seen by the first read after it
commits (state change, new event, new mission, replan), on SQLite and PostgreSQL; two services
on two databases share nothing; a view read before a commit and stored after it is never
served; memory stays within its caps."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from api.fleet.interface import NullFleet
from api.main import create_app
from api.store import crud
from api.store.read_cache import MISSIONS, ReadCache, cache_of, mission_dep

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY
PLANNED = {"start": False, "n_vehicles": 4, "planner": "greedy"}


def _create(client: TestClient) -> str:
    r = client.post("/missions", json=PLANNED, headers=AUTH)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def _get(client: TestClient, path: str) -> dict:
    r = client.get(path, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    return r.json()


def _hits(client: TestClient) -> int:
    return int(client.app.state.read_cache.stats()["hits"])  # type: ignore[attr-defined]


# ----------------------------------------------------------------------------- the class
def test_a_change_after_the_token_hides_the_view():
    c = ReadCache()
    token = c.token()
    c.changed([mission_dep("a")])  # a write committed while the view was being read
    c.put(("mission", "a"), [mission_dep("a")], token, b"old")
    assert c.get(("mission", "a")) is None  # never stored: it may predate the write
    token = c.token()
    c.put(("mission", "a"), [mission_dep("a")], token, b"new")
    assert c.get(("mission", "a")) == b"new"
    c.changed([mission_dep("b")])  # another mission: this view stands
    assert c.get(("mission", "a")) == b"new"
    c.changed([mission_dep("a")])
    assert c.get(("mission", "a")) is None
    c.put(("l",), [MISSIONS], c.token(), b"list")
    c.changed_everything()
    assert c.get(("l",)) is None


def test_entries_and_bytes_are_capped_least_recently_used_out():
    c = ReadCache(max_entries=3, max_bytes=400)
    for k in range(5):
        c.put(k, [MISSIONS], c.token(), b"x" * 10)
    assert c.stats()["views"] == 3
    assert c.get(0) is None and c.get(1) is None and c.get(4) == b"x" * 10
    c.get(2)  # 2 is now the most recently used
    c.put(5, [MISSIONS], c.token(), b"y" * 10)
    assert c.get(3) is None and c.get(2) is not None
    c.put("big", [MISSIONS], c.token(), b"z" * 101)  # over a quarter of the bytes: not kept
    assert c.get("big") is None
    for k in range(10):
        c.put(("b", k), [MISSIONS], c.token(), b"w" * 90)
    assert c.stats()["bytes"] <= 400
    off = ReadCache(max_bytes=0)
    off.put("k", [MISSIONS], off.token(), b"v")
    assert off.get("k") is None


def test_forgotten_change_marks_make_misses_not_stale_hits():
    c = ReadCache(max_tracked=2)
    token = c.token()
    c.changed([mission_dep("a")])
    c.changed([mission_dep("b")])
    c.changed([mission_dep("c")])  # a's mark is folded into the floor
    assert c.stats()["tracked"] == 2
    c.put(("mission", "a"), [mission_dep("a")], token, b"old")
    assert c.get(("mission", "a")) is None
    c.put(("mission", "a"), [mission_dep("a")], c.token(), b"new")
    assert c.get(("mission", "a")) == b"new"


# ----------------------------------------------------------------------------- through the API
@pytest.mark.both_databases
def test_every_write_is_seen_by_the_next_read(client):
    mid = _create(client)
    engine = client.app.state.engine
    view = _get(client, f"/missions/{mid}")
    assert view["state"] == "planned" and [e["kind"] for e in view["events"]] == ["planned"]
    hits = _hits(client)
    assert _get(client, f"/missions/{mid}") == view
    assert _hits(client) == hits + 1  # the second read came from the cache
    listing = _get(client, "/missions?limit=20")
    assert listing["count"] == 1 and listing["data"][0]["state"] == "planned"

    # a state change, then at once a read
    with Session(engine) as s:
        crud.update_mission(session=s, mission_id=mid, state="aborted", reason="by a test")
    view = _get(client, f"/missions/{mid}")
    assert view["state"] == "aborted" and view["reason"] == "by a test"
    assert _get(client, "/missions?limit=20")["data"][0]["state"] == "aborted"

    # a new event
    with Session(engine) as s:
        crud.add_event(session=s, kind="note", reason="written by a test", mission_id=mid)
    assert [e["kind"] for e in _get(client, f"/missions/{mid}")["events"]] == ["planned", "note"]

    # a replan: a new plan version, the row's counters and progress
    with Session(engine) as s:
        m = crud.get_mission(session=s, mission_id=mid)
        assert m is not None
        plan = crud.latest_plan(session=s, mission_id=mid)
        assert plan is not None
        crud.add_plan(
            session=s,
            mission_id=mid,
            version=2,
            reason="replanned by a test",
            plan=plan.plan,
            roster={int(k): v for k, v in plan.roster.items()},
            base_slot=3,
        )
        crud.update_mission(
            session=s,
            mission_id=mid,
            replans=m.replans + 1,
            progress={**m.progress, "plan_version": 2},
        )
    view = _get(client, f"/missions/{mid}")
    assert view["replans"] == 1 and view["plan_version"] == 2
    assert (
        _get(
            client,
            f"/missions/{mid}/plan",
        )["version"]
        == 2
    )

    # a new mission through the API: the list (count and first page) has it at once
    other = _create(client)
    listing = _get(client, "/missions?limit=20")
    assert listing["count"] == 2 and listing["data"][0]["id"] == other
    assert _get(client, f"/missions/{other}")["id"] == other


@pytest.mark.both_databases
def test_a_rolled_back_write_changes_nothing_and_pages_stay_apart(client):
    mid = _create(client)
    _create(client)
    first = _get(client, "/missions?limit=1")
    second = _get(client, "/missions?limit=1&offset=1")
    assert first["data"][0]["id"] != second["data"][0]["id"]
    assert _get(client, "/missions?state=aborted")["count"] == 0
    with Session(client.app.state.engine) as s:
        m = crud.get_mission(session=s, mission_id=mid)
        assert m is not None
        m.state = "failed"
        s.add(m)
        s.flush()
        s.rollback()
    assert _get(client, f"/missions/{mid}")["state"] == "planned"
    r = client.post(f"/missions/{mid}/abort", headers=AUTH)
    assert r.status_code == 200, r.text
    assert _get(client, f"/missions/{mid}")["state"] == "aborted"
    assert _get(client, "/missions?state=aborted")["count"] == 1
    assert _get(client, "/missions?limit=1&offset=1")["count"] == 2


def test_two_services_on_two_databases_share_nothing(tmp_path):
    from tests.api.conftest import make_settings

    apps = [
        create_app(
            make_settings(f"sqlite:///{tmp_path / name}.db"), fleet_factory=lambda s: NullFleet()
        )
        for name in ("a", "b")
    ]
    with TestClient(apps[0]) as a, TestClient(apps[1]) as b:
        assert a.app.state.read_cache is not b.app.state.read_cache  # type: ignore[attr-defined]
        ma, mb = _create(a), _create(b)
        va, vb = _get(a, f"/missions/{ma}"), _get(b, f"/missions/{mb}")
        assert a.get(f"/missions/{mb}", headers=AUTH).status_code == 404
        assert b.get(f"/missions/{ma}", headers=AUTH).status_code == 404
        with Session(a.app.state.engine) as s:  # type: ignore[attr-defined]
            crud.update_mission(session=s, mission_id=ma, state="aborted")
        assert _get(a, f"/missions/{ma}")["state"] == "aborted"
        hits = _hits(b)
        assert _get(b, f"/missions/{mb}") == vb  # b's view still stands, from b's cache
        assert _hits(b) == hits + 1
        assert _get(a, "/missions")["count"] == 1 and _get(b, "/missions")["count"] == 1
        assert va["id"] == ma
        assert cache_of(a.app.state.engine) is a.app.state.read_cache  # type: ignore[attr-defined]


def test_the_cache_off_still_answers(settings_factory):
    app = create_app(settings_factory(read_cache_bytes=0), fleet_factory=lambda s: NullFleet())
    with TestClient(app) as c:
        mid = _create(c)
        assert _get(c, f"/missions/{mid}")["state"] == "planned"
        with Session(c.app.state.engine) as s:  # type: ignore[attr-defined]
            crud.update_mission(session=s, mission_id=mid, state="aborted")
        assert _get(c, f"/missions/{mid}")["state"] == "aborted"
        assert c.app.state.read_cache.stats()["views"] == 0  # type: ignore[attr-defined]


def test_a_page_joined_from_cached_rows_is_the_models_json(client):
    from api.schemas import MissionsPublic

    ids = [_create(client) for _ in range(3)]
    with Session(client.app.state.engine) as s:  # type: ignore[attr-defined]
        crud.update_mission(session=s, mission_id=ids[0], state="aborted", reason="é ünïcode")
        rows = crud.list_missions(s, limit=10)
        want = MissionsPublic(data=[crud.mission_public(m) for m in rows], count=7)
        assert crud.missions_page_json(rows, count=7) == want.model_dump_json().encode()
        assert crud.missions_page_json([], count=0) == b'{"data":[],"count":0}'
    page = _get(client, "/missions")
    assert page["count"] == 3 and {m["id"] for m in page["data"]} == set(ids)
    assert MissionsPublic.model_validate(page).data[-1].reason == "é ünïcode"


@pytest.mark.both_databases
def test_a_written_row_is_the_row_read_back(client):
    """The writes do not read their row back (crud._settle): what they return gives the views a
    fresh read gives (times as aware UTC datetimes, as the databases return them)."""
    r = client.post("/missions", json=PLANNED, headers=AUTH)
    assert r.status_code == 201
    created = r.json()
    got = _get(client, f"/missions/{created['id']}")
    assert {**got, "events": []} == created
    engine = client.app.state.engine
    with Session(engine, expire_on_commit=False) as s:
        written = crud.update_mission(
            session=s, mission_id=created["id"], state="aborted", reason="settled"
        )
        ev = crud.add_event(session=s, kind="note", mission_id=created["id"])
    assert written is not None and written.updated_at.utcoffset() is not None
    with Session(engine) as s:
        fresh = crud.get_mission(session=s, mission_id=created["id"])
        assert fresh is not None
        assert fresh.updated_at == written.updated_at and fresh.created_at == written.created_at
        want = crud._mission_public(fresh, events=None).model_dump_json()
        stored = crud.list_events(session=s, mission_id=created["id"])[-1]
        assert crud.event_public(stored) == crud.event_public(ev)
    assert crud._mission_public(written, events=None).model_dump_json() == want


@pytest.mark.both_databases
def test_the_page_read_by_row_versions_is_the_models_json(client):
    """``crud.missions_page`` (versions off the index, cached JSON, whole rows only for the
    uncached) gives what the page of ``list_missions`` and ``count_missions`` gives, cached or
    not, for every state filter and page."""
    ids = [_create(client) for _ in range(5)]
    assert client.post(f"/missions/{ids[1]}/abort", headers=AUTH).status_code == 200
    engine = client.app.state.engine
    for cold in (True, False):
        if cold:
            crud._public_json_cache._items.clear()
            crud._public_cache._items.clear()
        for state, offset, limit in [
            (None, 0, 20),
            (None, 1, 2),
            ("aborted", 0, 5),
            ("planned", 3, 9),
        ]:
            with Session(engine) as s:
                fast = crud.missions_page(s, offset=offset, limit=limit, state=state)
            with Session(engine) as s:
                rows = crud.list_missions(s, offset=offset, limit=limit, state=state)
                want = crud.missions_page_json(
                    rows, count=crud.count_missions(session=s, state=state)
                )
            assert fast == want, (state, offset, limit)
    with Session(engine) as s:
        assert crud.missions_page(s, state="a\x00b") == b'{"data":[],"count":0}'
