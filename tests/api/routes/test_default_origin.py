"""One default origin for every command: ``serve`` (Settings.home_lat/home_lon), ``emulate
--home``, ``mission build --origin`` and a scenario without ``area.origin`` all read
:data:`sim.geo.DEFAULT_ORIGIN`."""

from __future__ import annotations

import json

from api.cli import build_parser, main
from api.config import Settings
from mavlink_bridge.geodesy import GeoOrigin
from sim import geo
from sim.config import parse_scenario


def _built_origin(tmp_path, capsys) -> tuple[float, float]:
    """The origin ``mission build`` uses without ``--origin`` (its ``--json`` says)."""
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"grid": [5, 5], "uavs": [{"id": 0, "cells": [[4, 0], [3, 0]]}]}))
    capsys.readouterr()
    assert (
        main(["mission", "build", "--plan-json", str(plan), "--out", str(tmp_path / "m"), "--json"])
        == 0
    )
    lat, lon, _ = json.loads(capsys.readouterr().out)["origin"]
    return (lat, lon)


def _defaults(monkeypatch, tmp_path, capsys) -> dict[str, tuple[float, float]]:
    for var in ("SWARMPLAN_HOME_LAT", "SWARMPLAN_HOME_LON"):
        monkeypatch.delenv(var, raising=False)
    parser = build_parser()
    build = GeoOrigin(*_built_origin(tmp_path, capsys))
    emulate = parser.parse_args(["emulate", "--vehicles", "2"]).home
    serve = Settings(_env_file=None)
    scenario = geo.scenario_origin(parse_scenario({}))
    return {
        "mission build --origin": (build.lat_deg, build.lon_deg),
        "emulate --home": (float(emulate[0]), float(emulate[1])),
        "serve (SWARMPLAN_HOME_LAT/LON)": (serve.home_lat, serve.home_lon),
        "scenario without area.origin": (scenario.lat_deg, scenario.lon_deg),
    }


def test_serve_emulate_and_scenarios_share_the_default_origin(monkeypatch, tmp_path, capsys):
    d = _defaults(monkeypatch, tmp_path, capsys)
    want = (geo.DEFAULT_ORIGIN.lat_deg, geo.DEFAULT_ORIGIN.lon_deg)
    for name in (
        "emulate --home",
        "serve (SWARMPLAN_HOME_LAT/LON)",
        "scenario without area.origin",
    ):
        assert d[name] == want, name


def test_mission_build_shares_the_default_origin(monkeypatch, tmp_path, capsys):
    d = _defaults(monkeypatch, tmp_path, capsys)
    assert d["mission build --origin"] == (
        geo.DEFAULT_ORIGIN.lat_deg,
        geo.DEFAULT_ORIGIN.lon_deg,
    ), d
