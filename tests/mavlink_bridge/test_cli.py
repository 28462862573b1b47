"""``swarmplan mission ...`` and ``swarmplan vehicles`` through the real CLI entry point."""

from __future__ import annotations

import json

import pytest

from api.cli import build_parser, main
from mavlink_bridge.formats import read_mission_file
from mavlink_bridge.geodesy import GeoOrigin
from mavlink_bridge.mission import build_mission, missions_equal

PLAN = {
    "algo": "greedy",
    "n_uav": 2,
    "grid": [5, 5],
    "strategic": [],
    "predicted": {},
    "decision_ms": 0.1,
    "uavs": [
        {"id": 0, "cells": [[4, 0], [3, 0], [2, 0], [2, 1]]},
        {"id": 1, "cells": [[4, 1], [3, 1], [3, 2]]},
    ],
}


@pytest.fixture
def plan_file(tmp_path):
    p = tmp_path / "plan.json"
    p.write_text(json.dumps(PLAN))
    return p


@pytest.mark.parametrize(
    ("firmware", "fmt"),
    [("px4", "plan"), ("ardupilot", "waypoints"), ("px4", "waypoints"), ("ardupilot", "plan")],
)
def test_build_writes_one_file_per_uav(plan_file, tmp_path, capsys, scenario, firmware, fmt):
    out = tmp_path / "missions"
    rc = main(
        [
            "mission",
            "build",
            "--plan-json",
            str(plan_file),
            "--out",
            str(out),
            "--origin",
            "47.1,8.2,400",
            "--firmware",
            firmware,
            "--format",
            fmt,
            "--json",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert [f["uav"] for f in res["files"]] == [0, 1]
    origin = GeoOrigin(47.1, 8.2, 400.0)
    for uid in (0, 1):
        path = out / f"uav-{uid}.{fmt}"
        assert path.is_file()
        expect = build_mission(PLAN, uid, origin=origin, scenario=scenario, firmware=firmware)
        assert missions_equal(
            expect, read_mission_file(path, firmware=firmware).items, ignore_current=False
        )


def _error(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln]
    assert len(lines) == 1 and lines[0].startswith("swarmplan: error: ")
    return lines[0]


def test_bad_input_gives_one_line_naming_the_flag(plan_file, tmp_path, capsys):
    out = str(tmp_path / "o")
    assert "--plan-json" in _error(
        capsys, ["mission", "build", "--plan-json", str(tmp_path / "no.json"), "--out", out]
    )
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    assert "--plan-json" in _error(
        capsys, ["mission", "build", "--plan-json", str(bad), "--out", out]
    )
    assert "--origin" in _error(
        capsys,
        ["mission", "build", "--plan-json", str(plan_file), "--out", out, "--origin", "95,1"],
    )
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({**PLAN, "grid": [3, 3]}))
    assert "--scenario" in _error(
        capsys, ["mission", "build", "--plan-json", str(wrong), "--out", out]
    )
    assert "--connect" in _error(capsys, ["vehicles", "--connect", "bogus", "--listen-s", "0.1"])
    assert "--sysid" in _error(
        capsys,
        [
            "mission",
            "upload",
            "--connect",
            "udpin://127.0.0.1:0",
            "--sysid",
            "0",
            "--plan",
            "x.plan",
        ],
    )
    assert "no such file" in _error(
        capsys,
        [
            "mission",
            "upload",
            "--connect",
            "udpin://127.0.0.1:0",
            "--sysid",
            "1",
            "--plan",
            str(tmp_path / "none.plan"),
        ],
    )
    assert "--out" in _error(
        capsys,
        [
            "mission",
            "download",
            "--connect",
            "udpin://127.0.0.1:0",
            "--sysid",
            "1",
            "--out",
            str(tmp_path / "m.txt"),
        ],
    )
    assert "--listen-s" in _error(
        capsys, ["vehicles", "--connect", "udpin://127.0.0.1:0", "--listen-s", "0"]
    )


def test_unwritable_out_is_one_line(plan_file, tmp_path, capsys):
    # issue 13: `mission build --out /proc/forbidden` was a 21-line traceback
    line = _error(
        capsys, ["mission", "build", "--plan-json", str(plan_file), "--out", "/proc/forbidden"]
    )
    assert "--out" in line and "/proc/forbidden" in line and "write" in line
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    line = _error(
        capsys, ["mission", "build", "--plan-json", str(plan_file), "--out", str(blocker / "sub")]
    )
    assert "--out" in line


def test_bad_connect_url_is_said_once(capsys):
    # issue 13: `vehicles --backend mavsdk --connect bogus://x` printed its message twice
    for backend in ("mavsdk", "pymavlink"):
        line = _error(
            capsys,
            ["vehicles", "--backend", backend, "--connect", "bogus://x", "--listen-s", "0.1"],
        )
        assert line.count("--connect") == 1 and line.count("no known scheme") == 1, line
    line = _error(
        capsys,
        [
            "mission",
            "upload",
            "--connect",
            "udpin://127.0.0.1:0",
            "--sysid",
            "1",
            "--plan",
            "x.plan",
            "--timeout-s",
            "0",
        ],
    )
    assert "--timeout-s" in line


def test_missing_vehicle_times_out_cleanly(tmp_path, capsys, plan_file):
    main(["mission", "build", "--plan-json", str(plan_file), "--out", str(tmp_path)])
    capsys.readouterr()
    line = _error(
        capsys,
        [
            "mission",
            "upload",
            "--connect",
            "udpin://127.0.0.1:0",
            "--sysid",
            "3",
            "--plan",
            str(tmp_path / "uav-0.plan"),
            "--timeout-s",
            "0.3",
        ],
    )
    assert "sysids [3]" in line


def test_bench_bridge_is_registered():
    args = build_parser().parse_args(["bench", "bridge", "--json"])
    assert args.json and callable(args.func)


def test_upload_download_and_vehicles_against_the_emulator(plan_file, tmp_path, capsys):
    emulator = pytest.importorskip("sim.emulator")
    main(
        [
            "mission",
            "build",
            "--plan-json",
            str(plan_file),
            "--out",
            str(tmp_path),
            "--format",
            "plan",
        ]
    )
    capsys.readouterr()
    with emulator.EmulatorSwarm(
        2, base_port=0, gcs_port=None, home_lat_lon=(47.397742, 8.545594), speedup=50.0
    ) as swarm:
        url = f"udpout://127.0.0.1:{swarm.ports[2]}"
        assert main(["vehicles", "--connect", url, "--listen-s", "1.2", "--json"]) == 0
        seen = json.loads(capsys.readouterr().out)
        assert [v["sysid"] for v in seen["vehicles"]] == [2]
        v = seen["vehicles"][0]
        assert v["firmware"] == "px4" and v["lat_deg"] is not None and v["battery_fraction"] > 0.5
        assert (
            main(
                [
                    "mission",
                    "upload",
                    "--connect",
                    url,
                    "--sysid",
                    "2",
                    "--plan",
                    str(tmp_path / "uav-1.plan"),
                    "--json",
                ]
            )
            == 0
        )
        res = json.loads(capsys.readouterr().out)
        assert res["items"] == 4 and res["firmware"] == "px4" and res["started"] is False
        assert (
            main(
                [
                    "mission",
                    "download",
                    "--connect",
                    url,
                    "--sysid",
                    "2",
                    "--out",
                    str(tmp_path / "back.plan"),
                ]
            )
            == 0
        )
        sent = read_mission_file(tmp_path / "uav-1.plan").items
        back = read_mission_file(tmp_path / "back.plan").items
        assert missions_equal(sent, back, ignore_current=False)
        assert (
            main(
                [
                    "mission",
                    "upload",
                    "--connect",
                    url,
                    "--sysid",
                    "2",
                    "--plan",
                    str(tmp_path / "uav-1.plan"),
                    "--start",
                ]
            )
            == 0
        )
        swarm.wait_until(2, lambda s: s.armed, timeout_s=5)
        assert (
            main(
                ["vehicles", "--connect", url, "--listen-s", "1.0", "--backend", "mavsdk", "--json"]
            )
            == 0
        )
        out = capsys.readouterr().out
        assert json.loads(out[out.index("{") :])["vehicles"][0]["sysid"] == 2


def test_build_writes_the_area_as_the_plans_geofence(plan_file, tmp_path, capsys):
    out = tmp_path / "missions"
    assert (
        main(
            [
                "mission",
                "build",
                "--plan-json",
                str(plan_file),
                "--out",
                str(out),
                "--origin",
                "47.1,8.2,400",
                "--format",
                "plan",
            ]
        )
        == 0
    )
    from sim.config import Scenario
    from sim.geo import area_ring_lonlat

    ring = area_ring_lonlat(Scenario(), GeoOrigin(47.1, 8.2, 400.0))[:-1]
    for uid in (0, 1):
        doc = json.loads((out / f"uav-{uid}.plan").read_text())
        (poly,) = doc["geoFence"]["polygons"]
        assert poly["inclusion"] is True
        got = [c for vertex in poly["polygon"] for c in vertex]
        assert got == pytest.approx([c for lon, lat in ring for c in (lat, lon)], abs=1e-9)
