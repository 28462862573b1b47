"""QGroundControl ``.plan`` and Mission Planner ``.waypoints`` files, read and written.

Both formats keep the home position apart from what PX4 flies:

* ``.plan`` (JSON, QGC's mission version 2): ``mission.plannedHomePosition`` is home
  ``[lat, lon, alt_amsl]``; ``mission.items`` never hold it. So an ArduPilot mission's item 0
  (home) is written to ``plannedHomePosition`` and put back in front on reading a file whose
  ``firmwareType`` is 3. ``firmwareType`` is 12 (PX4) or 3 (ArduPilot).
* ``.waypoints`` (``QGC WPL 110``, tab-separated): row 0 is always home. For ArduPilot it is
  item 0; for PX4 it is dropped on reading (``firmware="px4"``) and made from the takeoff's
  position on writing.

A ``.plan`` carries the area as its ``geoFence``: each inclusion polygon is a list of
``[lat, lon]`` vertices, not closed (QGC's ``QGCMapPolygon`` form), ``"inclusion": true``.
PX4 and ArduPilot upload it as the fence mission type; ``.waypoints`` has no fence.

Frames in files are the float forms QGC writes (``GLOBAL_RELATIVE_ALT`` 3 for the ``_INT`` 6 the
wire uses, 10 for 11, 0 for 5); reading maps 3 and 10 back. NaN params are ``null`` in ``.plan``
and ``NaN`` in ``.waypoints``; floats are written in full (``repr``) so that
build -> write -> read gives bit-equal items (:func:`~mavlink_bridge.mission.missions_equal`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_bridge.errors import MissionFileError
from mavlink_bridge.mission import MissionItem, validate_mission
from sim.mavlink_enums import GLOBAL_FRAMES, Autopilot, Firmware, MavCmd, MavFrame

__all__ = [
    "MissionFile",
    "to_qgc_plan",
    "from_qgc_plan",
    "to_waypoints",
    "from_waypoints",
    "write_mission_file",
    "read_mission_file",
    "convert_convention",
]

_TO_FILE_FRAME: dict[int, int] = {
    MavFrame.GLOBAL_RELATIVE_ALT_INT: MavFrame.GLOBAL_RELATIVE_ALT,
    MavFrame.GLOBAL_TERRAIN_ALT_INT: MavFrame.GLOBAL_TERRAIN_ALT,
    MavFrame.GLOBAL_INT: MavFrame.GLOBAL,
}
_FROM_FILE_FRAME: dict[int, int] = {
    MavFrame.GLOBAL_RELATIVE_ALT: MavFrame.GLOBAL_RELATIVE_ALT_INT,
    MavFrame.GLOBAL_TERRAIN_ALT: MavFrame.GLOBAL_TERRAIN_ALT_INT,
}
_GLOBAL = GLOBAL_FRAMES
#: commands whose position QGC shows with an altitude (and that give a mission's home)
_ALTITUDE_COMMANDS = frozenset({MavCmd.NAV_WAYPOINT, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF})
#: QGC's ``AltitudeMode`` (``QGroundControlQmlGlobal::AltMode``) of a file frame
_QGC_ALTITUDE_MODE: dict[int, int] = {
    MavFrame.GLOBAL_RELATIVE_ALT: 1,
    MavFrame.GLOBAL_TERRAIN_ALT: 3,
}
_QGC_ALTITUDE_MODE_AMSL = 2


@dataclass(frozen=True)
class MissionFile:
    """What a mission file holds: items in the wire convention of ``firmware``, and home."""

    items: list[MissionItem]
    firmware: Firmware
    home: tuple[float, float, float] | None  # lat_deg, lon_deg, alt_amsl_m
    cruise_speed_m_s: float | None = None
    #: inclusion fence polygons of a ``.plan``, each a tuple of (lat_deg, lon_deg) vertices
    geofence: tuple[tuple[tuple[float, float], ...], ...] = ()


def _num(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _val(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        raise MissionFileError(f"{where}: {v!r} is not a number") from None


def _home_from(items: Sequence[MissionItem], alt_amsl_m: float) -> tuple[float, float, float]:
    for it in items:
        if it.frame in _GLOBAL and it.command in _ALTITUDE_COMMANDS:
            return (it.x / 1e7, it.y / 1e7, alt_amsl_m)
    return (0.0, 0.0, alt_amsl_m)


def convert_convention(
    items: Sequence[MissionItem],
    *,
    source: Firmware | str,
    target: Firmware | str,
    home_alt_amsl_m: float = 0.0,
) -> list[MissionItem]:
    """The same mission in the other firmware's seq convention (adds or drops the home item)."""
    src, dst = Firmware.parse(source), Firmware.parse(target)
    items = list(items)
    if src is dst:
        return items
    if dst is Firmware.ARDUPILOT:
        lat, lon, alt = _home_from(items, home_alt_amsl_m)
        home = MissionItem(
            seq=0,
            command=int(MavCmd.NAV_WAYPOINT),
            frame=int(MavFrame.GLOBAL),
            x=int(round(lat * 1e7)),
            y=int(round(lon * 1e7)),
            z=float(np.float32(alt)),
            current=1,
        )
        return [home] + [replace(it, seq=it.seq + 1, current=0) for it in items]
    rest = items[1:]
    return [replace(it, seq=k, current=1 if k == 0 else 0) for k, it in enumerate(rest)]


# ---- QGroundControl .plan --------------------------------------------------------------------


def to_qgc_plan(
    items: Sequence[MissionItem],
    *,
    firmware: Firmware | str,
    home: tuple[float, float, float] | None = None,
    cruise_speed_m_s: float = 10.0,
    hover_speed_m_s: float | None = None,
    home_alt_amsl_m: float = 0.0,
    geofence: Sequence[Sequence[tuple[float, float]]] = (),
) -> dict[str, Any]:
    """A QGroundControl ``.plan`` document (a JSON-ready dict) for ``items``.

    :param geofence: inclusion polygons, each a sequence of ``(lat_deg, lon_deg)`` vertices (a
        closing vertex equal to the first is dropped): the area the vehicle must stay in."""
    fw = Firmware.parse(firmware)
    items = list(items)
    body = items
    if fw is Firmware.ARDUPILOT and items:
        h = items[0]
        home = home or (h.x / 1e7, h.y / 1e7, float(h.z))
        body = items[1:]
    home = home or _home_from(items, home_alt_amsl_m)
    out_items = []
    for k, it in enumerate(body):
        frame = _TO_FILE_FRAME.get(it.frame, it.frame)
        glob = it.frame in _GLOBAL
        p5 = it.x / 1e7 if glob else float(it.x)
        p6 = it.y / 1e7 if glob else float(it.y)
        entry: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": k + 1,
            "frame": int(frame),
            "params": [
                _num(it.param1),
                _num(it.param2),
                _num(it.param3),
                _num(it.param4),
                p5,
                p6,
                _num(it.z),
            ],
            "type": "SimpleItem",
        }
        if glob and it.command in _ALTITUDE_COMMANDS:
            entry["Altitude"] = _num(it.z)
            entry["AltitudeMode"] = _QGC_ALTITUDE_MODE.get(frame, _QGC_ALTITUDE_MODE_AMSL)
            entry["AMSLAltAboveTerrain"] = None
        out_items.append(entry)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "swarmplan",
        "mission": {
            "version": 2,
            "firmwareType": fw.autopilot_id,
            "vehicleType": 2,
            "cruiseSpeed": float(cruise_speed_m_s),
            "hoverSpeed": float(
                hover_speed_m_s if hover_speed_m_s is not None else cruise_speed_m_s
            ),
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [float(home[0]), float(home[1]), float(home[2])],
            "items": out_items,
        },
        "geoFence": {
            "circles": [],
            "polygons": [_fence_polygon(p) for p in geofence],
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
    }


def _fence_polygon(vertices: Sequence[tuple[float, float]]) -> dict[str, Any]:
    pts = [[float(lat), float(lon)] for lat, lon in vertices]
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise MissionFileError(f"geofence: a polygon needs at least 3 vertices, got {len(pts)}")
    return {"inclusion": True, "polygon": pts, "version": 1}


def _read_fence(doc: dict[str, Any], source: str) -> tuple[tuple[tuple[float, float], ...], ...]:
    fence = doc.get("geoFence")
    if not isinstance(fence, dict):
        return ()
    out = []
    for k, poly in enumerate(fence.get("polygons") or []):
        where = f"{source}: geoFence.polygons[{k}]"
        pts = poly.get("polygon") if isinstance(poly, dict) else None
        if not isinstance(pts, list) or not all(isinstance(p, list) and len(p) >= 2 for p in pts):
            raise MissionFileError(f"{where}.polygon: needs a list of [lat, lon] vertices")
        if not poly.get("inclusion", True):
            continue  # exclusion zones are not areas to fly
        out.append(
            tuple((_val(p[0], f"{where}.polygon"), _val(p[1], f"{where}.polygon")) for p in pts)
        )
    return tuple(out)


def from_qgc_plan(doc: dict[str, Any], *, source: str = ".plan") -> MissionFile:
    """Items of a ``.plan`` document (only ``SimpleItem``s; complex items are refused)."""
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f'{source}: not a QGroundControl plan (fileType must be "Plan")')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFileError(f"{source}: mission.items is missing")
    fw = Firmware.from_autopilot(int(mission.get("firmwareType", Autopilot.PX4))) or Firmware.PX4
    home_raw = mission.get("plannedHomePosition")
    home = None
    if isinstance(home_raw, list) and len(home_raw) >= 2:
        home = (
            _val(home_raw[0], f"{source}: plannedHomePosition[0]"),
            _val(home_raw[1], f"{source}: plannedHomePosition[1]"),
            _val(home_raw[2] if len(home_raw) > 2 else 0.0, f"{source}: plannedHomePosition[2]"),
        )
    items: list[MissionItem] = []
    if fw is Firmware.ARDUPILOT:
        if home is None:
            raise MissionFileError(
                f"{source}: an ArduPilot plan needs mission.plannedHomePosition [lat, lon, alt]"
            )
        items.append(
            MissionItem(
                seq=0,
                command=int(MavCmd.NAV_WAYPOINT),
                frame=int(MavFrame.GLOBAL),
                x=int(round(home[0] * 1e7)),
                y=int(round(home[1] * 1e7)),
                z=float(np.float32(home[2])),
            )
        )
    for k, entry in enumerate(mission["items"]):
        where = f"{source}: mission.items[{k}]"
        if not isinstance(entry, dict) or entry.get("type") != "SimpleItem":
            raise MissionFileError(
                f"{where}: only SimpleItem is supported (got {entry.get('type') if isinstance(entry, dict) else entry!r});"
                " convert complex items (surveys) to waypoints in QGroundControl first"
            )
        params = entry.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}.params: needs 7 values [p1..p7]")
        p = [_val(v, f"{where}.params[{i}]") for i, v in enumerate(params)]
        try:
            file_frame = int(entry["frame"])
            command = int(entry["command"])
        except (KeyError, TypeError, ValueError):
            raise MissionFileError(f"{where}: needs integer 'command' and 'frame'") from None
        frame = int(_FROM_FILE_FRAME.get(file_frame, file_frame))
        glob = frame in _GLOBAL
        if glob:
            x = 0 if math.isnan(p[4]) else int(round(p[4] * 1e7))
            y = 0 if math.isnan(p[5]) else int(round(p[5] * 1e7))
        else:
            x = 0 if math.isnan(p[4]) else int(p[4])
            y = 0 if math.isnan(p[5]) else int(p[5])
        items.append(
            MissionItem(
                seq=len(items),
                command=command,
                frame=frame,
                param1=float(np.float32(p[0])),
                param2=float(np.float32(p[1])),
                param3=float(np.float32(p[2])),
                param4=float(np.float32(p[3])),
                x=x,
                y=y,
                z=float(np.float32(0.0 if math.isnan(p[6]) else p[6])),
                autocontinue=1 if entry.get("autoContinue", True) else 0,
            )
        )
    if items:
        items[0] = replace(items[0], current=1)
    speed = mission.get("cruiseSpeed")
    return MissionFile(
        items=items,
        firmware=fw,
        home=home,
        cruise_speed_m_s=float(speed) if isinstance(speed, int | float) else None,
        geofence=_read_fence(doc, source),
    )


# ---- Mission Planner .waypoints --------------------------------------------------------------


def _fmt(v: float) -> str:
    return "NaN" if math.isnan(v) else repr(float(v))


def to_waypoints(
    items: Sequence[MissionItem], *, firmware: Firmware | str, home_alt_amsl_m: float = 0.0
) -> str:
    """A ``QGC WPL 110`` text; row 0 is home (see the module docstring)."""
    fw = Firmware.parse(firmware)
    rows = (
        list(items)
        if fw is Firmware.ARDUPILOT
        else convert_convention(
            items, source=Firmware.PX4, target=Firmware.ARDUPILOT, home_alt_amsl_m=home_alt_amsl_m
        )
    )
    lines = ["QGC WPL 110"]
    for it in rows:
        frame = _TO_FILE_FRAME.get(it.frame, it.frame)
        glob = it.frame in _GLOBAL
        lat = repr(it.x / 1e7) if glob else str(int(it.x))
        lon = repr(it.y / 1e7) if glob else str(int(it.y))
        lines.append(
            "\t".join(
                [
                    str(it.seq),
                    str(it.current),
                    str(int(frame)),
                    str(int(it.command)),
                    _fmt(it.param1),
                    _fmt(it.param2),
                    _fmt(it.param3),
                    _fmt(it.param4),
                    lat,
                    lon,
                    _fmt(it.z),
                    str(it.autocontinue),
                ]
            )
        )
    return "\n".join(lines) + "\n"


def from_waypoints(
    text: str, *, firmware: Firmware | str = Firmware.ARDUPILOT, source: str = ".waypoints"
) -> MissionFile:
    """Items of a ``.waypoints`` text in ``firmware``'s convention (PX4 drops the home row)."""
    fw = Firmware.parse(firmware)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("QGC WPL 110"):
        raise MissionFileError(
            f"{source}: line 1 must be 'QGC WPL 110' (a Mission Planner waypoint file)"
        )
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        cols = line.split("\t") if "\t" in line else line.split()
        if len(cols) != 12:
            raise MissionFileError(
                f"{source}: line {lineno} has {len(cols)} columns, expected 12 "
                "(INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE)"
            )
        try:
            idx, cur, frame, cmd = (int(c) for c in cols[:4])
            p = [float(c) for c in cols[4:11]]
            auto = int(cols[11])
        except ValueError:
            raise MissionFileError(f"{source}: line {lineno}: a column is not a number") from None
        if idx != len(items):
            raise MissionFileError(
                f"{source}: line {lineno}: index {idx}, expected {len(items)} (no gaps)"
            )
        wire_frame = int(_FROM_FILE_FRAME.get(frame, frame))
        glob = wire_frame in _GLOBAL
        x = int(round(p[4] * 1e7)) if glob else int(p[4])
        y = int(round(p[5] * 1e7)) if glob else int(p[5])
        items.append(
            MissionItem(
                seq=idx,
                command=cmd,
                frame=wire_frame,
                param1=float(np.float32(p[0])),
                param2=float(np.float32(p[1])),
                param3=float(np.float32(p[2])),
                param4=float(np.float32(p[3])),
                x=x,
                y=y,
                z=float(np.float32(p[6])),
                current=cur,
                autocontinue=auto,
            )
        )
    if not items:
        raise MissionFileError(f"{source}: no rows after the header; row 0 must be home")
    home = (items[0].x / 1e7, items[0].y / 1e7, float(items[0].z))
    if fw is Firmware.PX4:
        items = convert_convention(items, source=Firmware.ARDUPILOT, target=Firmware.PX4)
    return MissionFile(items=items, firmware=fw, home=home)


# ---- files -----------------------------------------------------------------------------------


def write_mission_file(
    path: str | Path,
    items: Sequence[MissionItem],
    *,
    firmware: Firmware | str,
    cruise_speed_m_s: float = 10.0,
    home_alt_amsl_m: float = 0.0,
    geofence: Sequence[Sequence[tuple[float, float]]] = (),
) -> Path:
    """Write ``.plan`` or ``.waypoints`` (by the suffix) after validating the items; a
    ``.plan`` holds ``geofence`` (see :func:`to_qgc_plan`)."""
    p = Path(path)
    validate_mission(items, firmware=firmware)
    if p.suffix == ".plan":
        doc = to_qgc_plan(
            items,
            firmware=firmware,
            cruise_speed_m_s=cruise_speed_m_s,
            home_alt_amsl_m=home_alt_amsl_m,
            geofence=geofence,
        )
        p.write_text(json.dumps(doc, indent=4, allow_nan=False) + "\n", encoding="utf-8")
    elif p.suffix == ".waypoints":
        p.write_text(
            to_waypoints(items, firmware=firmware, home_alt_amsl_m=home_alt_amsl_m),
            encoding="utf-8",
        )
    else:
        raise MissionFileError(
            f"{p}: unknown suffix {p.suffix!r}; use .plan (QGroundControl) or .waypoints (Mission Planner)"
        )
    return p


def read_mission_file(path: str | Path, *, firmware: Firmware | str | None = None) -> MissionFile:
    """Read a ``.plan`` or ``.waypoints``; with ``firmware``, items come in that convention."""
    p = Path(path)
    if not p.is_file():
        raise MissionFileError(f"{p}: no such file; give the path of a .plan or .waypoints file")
    text = p.read_text(encoding="utf-8")
    if p.suffix == ".plan":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise MissionFileError(f"{p}: not valid JSON ({err})") from None
        mf = from_qgc_plan(doc, source=str(p))
    elif p.suffix == ".waypoints" or text.startswith("QGC WPL"):
        mf = from_waypoints(text, firmware=firmware or Firmware.ARDUPILOT, source=str(p))
    else:
        raise MissionFileError(
            f"{p}: unknown suffix {p.suffix!r}; use .plan (QGroundControl) or .waypoints (Mission Planner)"
        )
    if firmware is not None and Firmware.parse(firmware) is not mf.firmware:
        alt = mf.home[2] if mf.home else 0.0
        mf = MissionFile(
            items=convert_convention(
                mf.items, source=mf.firmware, target=firmware, home_alt_amsl_m=alt
            ),
            firmware=Firmware.parse(firmware),
            home=mf.home,
            cruise_speed_m_s=mf.cruise_speed_m_s,
            geofence=mf.geofence,
        )
    return mf
