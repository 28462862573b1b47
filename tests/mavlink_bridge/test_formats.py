"""QGroundControl .plan and Mission Planner .waypoints: structure and round trips."""

from __future__ import annotations

import json
import math

import pytest

from mavlink_bridge.errors import MissionFileError
from mavlink_bridge.formats import (
    convert_convention,
    from_qgc_plan,
    from_waypoints,
    read_mission_file,
    to_qgc_plan,
    to_waypoints,
    write_mission_file,
)
from mavlink_bridge.mission import Firmware, build_mission, missions_equal

PLAN = {
    "grid": [5, 5],
    "uavs": [{"id": 0, "cells": [[4, 0], [3, 0], [2, 0], [2, 1], [1, 1], [1, 2], [1, 3]]}],
}


@pytest.fixture(params=["px4", "ardupilot"])
def built(request, scenario, origin):
    return request.param, build_mission(
        PLAN, 0, origin=origin, scenario=scenario, firmware=request.param
    )


def test_plan_document_structure(built, origin):
    fw, items = built
    doc = to_qgc_plan(items, firmware=fw, cruise_speed_m_s=10.0, home_alt_amsl_m=origin.alt_amsl_m)
    text = json.dumps(doc, allow_nan=False)  # NaN must be null
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert (
        m["version"] == 2
        and m["firmwareType"] == (12 if fw == "px4" else 3)
        and m["vehicleType"] == 2
    )
    assert m["cruiseSpeed"] == 10.0 and len(m["plannedHomePosition"]) == 3
    assert {"geoFence", "rallyPoints", "groundStation"} <= set(doc)
    first = m["items"][0]
    assert first["type"] == "SimpleItem" and first["command"] == 22 and first["frame"] == 3
    assert len(first["params"]) == 7 and first["doJumpId"] == 1
    assert len(m["items"]) == len(items) - (1 if fw == "ardupilot" else 0)  # home is not an item
    if fw == "px4":
        assert '"params": [0.0, 0.0, 0.0, null' in text


def test_plan_round_trip(built):
    fw, items = built
    doc = json.loads(json.dumps(to_qgc_plan(items, firmware=fw)))
    mf = from_qgc_plan(doc)
    assert mf.firmware is Firmware(fw)
    assert missions_equal(items, mf.items, ignore_current=False)


def test_waypoints_round_trip(built):
    fw, items = built
    text = to_waypoints(items, firmware=fw, home_alt_amsl_m=488.0)
    lines = text.splitlines()
    assert lines[0] == "QGC WPL 110"
    cols = lines[1].split("\t")
    assert len(cols) == 12 and cols[0] == "0" and cols[3] == "16"  # row 0 is home
    assert len(lines) - 1 == len(items) + (1 if fw == "px4" else 0)
    mf = from_waypoints(text, firmware=fw)
    assert missions_equal(items, mf.items, ignore_current=False)
    assert mf.home is not None and mf.home[2] == 488.0


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_files_round_trip_and_convert(built, tmp_path, suffix):
    fw, items = built
    path = write_mission_file(tmp_path / f"m{suffix}", items, firmware=fw, home_alt_amsl_m=488.0)
    assert missions_equal(items, read_mission_file(path, firmware=fw).items, ignore_current=False)
    other = "ardupilot" if fw == "px4" else "px4"
    conv = read_mission_file(path, firmware=other).items
    assert len(conv) == len(items) + (1 if other == "ardupilot" else -1)
    back = convert_convention(conv, source=other, target=fw, home_alt_amsl_m=488.0)
    assert missions_equal(items, back, ignore_current=False)


def test_bad_files(tmp_path):
    with pytest.raises(MissionFileError, match="no such file"):
        read_mission_file(tmp_path / "nope.plan")
    p = tmp_path / "x.txt"
    p.write_text("hello")
    with pytest.raises(MissionFileError, match="unknown suffix"):
        read_mission_file(p)
    p = tmp_path / "x.plan"
    p.write_text("{not json")
    with pytest.raises(MissionFileError, match="not valid JSON"):
        read_mission_file(p)
    p.write_text(json.dumps({"fileType": "Other"}))
    with pytest.raises(MissionFileError, match="fileType"):
        read_mission_file(p)
    p.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}))
    with pytest.raises(MissionFileError, match=r"items\[0\]: only SimpleItem"):
        read_mission_file(p)
    w = tmp_path / "x.waypoints"
    w.write_text("QGC WPL 110\n0\t1\t0\t16\n")
    with pytest.raises(MissionFileError, match="line 2 has 4 columns"):
        read_mission_file(w)
    w.write_text("hello\n")
    with pytest.raises(MissionFileError, match="QGC WPL 110"):
        read_mission_file(w)


def test_reads_a_mission_planner_file_with_spaces_and_nan():
    text = (
        "QGC WPL 110\n"
        "0 1 0 16 0 0 0 0 47.1 8.1 400 1\n"
        "1 0 3 22 0 0 0 NaN 47.1 8.1 30 1\n"
        "2 0 3 16 2.5 3 0 0 47.2 8.2 30 1\n"
        "3 0 2 20 0 0 0 0 0 0 0 1\n"
    )
    mf = from_waypoints(text, firmware="ardupilot")
    assert [it.command for it in mf.items] == [16, 22, 16, 20]
    assert (
        mf.items[2].x == 472_000_000 and mf.items[2].frame == 6 and math.isnan(mf.items[1].param4)
    )
    px4 = from_waypoints(text, firmware="px4")
    assert [it.seq for it in px4.items] == [0, 1, 2] and px4.items[0].current == 1


@pytest.mark.parametrize("seed", range(5))
def test_random_missions_round_trip_through_both_formats(seed, tmp_path):
    """Any mix of frames 0/2/6/11, NaN params, autocontinue 0/1 and int32 extremes comes back bit-equal."""
    import numpy as np

    from mavlink_bridge.mission import MissionItem

    rng = np.random.default_rng(seed)
    items = [
        MissionItem(
            seq=0,
            command=16,
            frame=0,
            x=int(rng.integers(-900_000_000, 900_000_000)),
            y=int(rng.integers(-1_800_000_000, 1_800_000_000)),
            z=float(np.float32(rng.uniform(0, 500))),
            current=1,
        )
    ]
    for k in range(1, 40):
        frame = int(rng.choice([2, 6, 11]))
        cmd = (
            int(rng.choice([16, 21, 22, 19]))
            if frame != 2
            else int(rng.choice([20, 177, 178, 112]))
        )
        p = [float(np.float32(v)) for v in rng.uniform(0, 100, 4)]
        if rng.random() < 0.3:
            p[3] = math.nan
        if cmd == 177:
            p[0] = float(rng.integers(0, k))
        glob = frame != 2
        items.append(
            MissionItem(
                seq=k,
                command=cmd,
                frame=frame,
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x=int(rng.integers(-900_000_000, 900_000_001)) if glob else 0,
                y=int(rng.integers(-1_800_000_000, 1_800_000_001)) if glob else 0,
                z=float(np.float32(rng.uniform(1, 1000))),
                autocontinue=int(rng.integers(0, 2)),
            )
        )
    for suffix in (".plan", ".waypoints"):
        path = write_mission_file(tmp_path / f"r{seed}{suffix}", items, firmware="ardupilot")
        back = read_mission_file(path, firmware="ardupilot").items
        assert missions_equal(items, back, ignore_current=False), suffix


def test_plan_geofence_is_the_area_and_reads_back(built, scenario, origin, tmp_path):
    from sim.geo import area_ring_lonlat

    fw, items = built
    ring = area_ring_lonlat(scenario, origin)  # closed [lon, lat]
    fence = [(lat, lon) for lon, lat in ring]
    doc = to_qgc_plan(items, firmware=fw, geofence=[fence])
    (poly,) = doc["geoFence"]["polygons"]
    # QGC's form: [lat, lon] vertices, the closing one dropped, an inclusion zone
    assert poly == {"inclusion": True, "polygon": [list(p) for p in fence[:-1]], "version": 1}
    assert doc["geoFence"]["version"] == 2 and doc["geoFence"]["circles"] == []
    assert from_qgc_plan(doc).geofence == (tuple(fence[:-1]),)
    path = write_mission_file(tmp_path / "f.plan", items, firmware=fw, geofence=[fence])
    assert read_mission_file(path).geofence == (tuple(fence[:-1]),)
    assert to_qgc_plan(items, firmware=fw)["geoFence"]["polygons"] == []  # none by default
    doc["geoFence"]["polygons"].append(
        {"inclusion": False, "polygon": [[1, 2], [3, 4], [5, 6]], "version": 1}
    )
    assert len(from_qgc_plan(doc).geofence) == 1  # an exclusion zone is not the area
    with pytest.raises(MissionFileError, match="at least 3 vertices"):
        to_qgc_plan(items, firmware=fw, geofence=[fence[:2]])
    doc["geoFence"]["polygons"] = [{"polygon": "nope"}]
    with pytest.raises(MissionFileError, match=r"geoFence\.polygons\[0\]\.polygon"):
        from_qgc_plan(doc)
