"""MAVSDK as a second, independent ground station (see the package docstring for why).

MAVSDK 4 is a ctypes binding of the C++ library (``libcmavsdk.so`` inside the wheel, no
``mavsdk_server``); its asyncio wrapper (``mavsdk.asyncio``) runs blocking calls in an executor.
Its ground station defaults to sysid 245 / component 190. These helpers open their own MAVSDK
instance on a URL, do one thing with a bounded wait, and destroy it:

* :func:`mavsdk_list_systems` — the systems MAVSDK discovers (``swarmplan vehicles --backend
  mavsdk``);
* :func:`mavsdk_download_mission` — a vehicle's mission through ``MissionRaw`` (works on PX4 and
  ArduPilot), as our :class:`~mavlink_bridge.mission.MissionItem` list, to cross-check uploads;
* :func:`mavsdk_import_qgc_plan` — MAVSDK's own reading of a QGroundControl ``.plan`` text
  (needs a connected system, as every MAVSDK plugin does), to cross-check our writer.

Every wait has a timeout; a MAVSDK failure raises :class:`InteropError` with its result code.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from mavlink_bridge.errors import BridgeError, BridgeTimeoutError
from mavlink_bridge.mission import MissionItem
from mavlink_bridge.transport import LinkKind, parse_url

__all__ = [
    "InteropError",
    "mavsdk_url",
    "mavsdk_list_systems",
    "mavsdk_download_mission",
    "mavsdk_import_qgc_plan",
]

log = logging.getLogger(__name__)


class InteropError(BridgeError):
    """A MAVSDK call failed (``result`` is MAVSDK's result name)."""

    def __init__(
        self, message: str, *, sysid: int | None = None, result: str | None = None
    ) -> None:
        super().__init__(message, sysid=sysid)
        self.result = result


_SCHEME = {
    LinkKind.UDP_IN: "udpin",
    LinkKind.UDP_OUT: "udpout",
    LinkKind.TCP_OUT: "tcpout",
    LinkKind.TCP_IN: "tcpin",
}


def mavsdk_url(url: str) -> str:
    """Our URL (MAVSDK or pymavlink form) in MAVSDK 4's form."""
    ep = parse_url(url)
    if ep.kind is LinkKind.SERIAL:
        return f"serial://{ep.device}:{ep.baud}"
    return f"{_SCHEME[ep.kind]}://{ep.host}:{ep.port}"


_mavsdk_log = logging.getLogger(__name__ + ".mavsdk")
_log_routed = False


def _route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (instead of its coloured stderr)."""
    global _log_routed
    if _log_routed:
        return
    from mavsdk import LogLevel, log_subscribe

    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def handler(level, message, file, line) -> bool:  # called on MAVSDK's threads
        _mavsdk_log.log(levels.get(level, logging.INFO), "%s", message)
        return True  # suppress MAVSDK's default output

    log_subscribe(handler)
    _log_routed = True


async def _open(url: str):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    _route_mavsdk_logs()

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    try:
        await m.add_any_connection(mavsdk_url(url))
    except Exception as err:  # MavsdkConnectionError and ctypes errors alike
        m.destroy()
        raise InteropError(f"--connect: MAVSDK could not open {url}: {err}") from None
    return m


_AUTOPILOT = {"PX4": "px4", "ARDUPILOT": "ardupilot"}


async def mavsdk_list_systems(url: str, *, listen_s: float = 3.0) -> list[dict[str, Any]]:
    """Systems MAVSDK sees on ``url`` after ``listen_s``: sysid, firmware, vehicle type, connected."""
    m = await _open(url)
    try:
        await asyncio.sleep(listen_s)
        out = []
        for s in await m.get_systems():
            ap = await s.autopilot_type()
            vt = await s.vehicle_type()
            out.append(
                {
                    "sysid": await s.get_system_id(),
                    "firmware": _AUTOPILOT.get(getattr(ap, "name", ""), None),
                    "autopilot": getattr(ap, "name", str(ap)),
                    "vehicle_type": getattr(vt, "name", str(vt)),
                    "connected": await s.is_connected(),
                    "has_autopilot": await s.has_autopilot(),
                }
            )
        return out
    finally:
        m.destroy()


async def _system(m, sysid: int, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for s in await m.get_systems():
            if await s.get_system_id() == sysid and await s.is_connected():
                return s
        await asyncio.sleep(0.05)
    raise BridgeTimeoutError(
        f"vehicle {sysid}: MAVSDK did not discover it within {timeout_s} s", sysid=sysid
    )


def _to_item(it) -> MissionItem:
    return MissionItem(
        seq=int(it.seq),
        command=int(it.command),
        frame=int(it.frame),
        param1=float(it.param1),
        param2=float(it.param2),
        param3=float(it.param3),
        param4=float(it.param4),
        x=int(it.x),
        y=int(it.y),
        z=float(it.z),
        current=int(it.current),
        autocontinue=int(it.autocontinue),
        mission_type=int(it.mission_type),
    )


async def mavsdk_download_mission(
    url: str, sysid: int, *, timeout_s: float = 10.0
) -> list[MissionItem]:
    """``MissionRaw.download_mission`` of vehicle ``sysid`` (bounded by ``timeout_s``)."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission_raw import MissionRawError

    m = await _open(url)
    try:
        system = await _system(m, sysid, timeout_s)
        plugin = MissionRawAsync(system)
        try:
            items = await asyncio.wait_for(plugin.download_mission(), timeout_s)
        except MissionRawError as err:
            raise InteropError(
                f"vehicle {sysid}: MAVSDK mission download failed: {err}",
                sysid=sysid,
                result=str(getattr(err, "result", "")),
            ) from None
        except TimeoutError:
            raise BridgeTimeoutError(
                f"vehicle {sysid}: MAVSDK mission download took over {timeout_s} s", sysid=sysid
            ) from None
        finally:
            plugin.destroy()
        return [_to_item(it) for it in items]
    finally:
        m.destroy()


async def mavsdk_import_qgc_plan(
    url: str, sysid: int, plan_text: str, *, timeout_s: float = 10.0
) -> list[MissionItem]:
    """MAVSDK's reading of a ``.plan`` text (its ``MissionRaw`` importer; needs a live system)."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.plugins.mission_raw import MissionRawError

    m = await _open(url)
    try:
        system = await _system(m, sysid, timeout_s)
        plugin = MissionRawAsync(system)
        try:
            data = await asyncio.wait_for(
                plugin.import_qgroundcontrol_mission_from_string(plan_text), timeout_s
            )
        except MissionRawError as err:
            raise InteropError(
                f"MAVSDK could not import the plan: {err}", result=str(getattr(err, "result", ""))
            ) from None
        finally:
            plugin.destroy()
        return [_to_item(it) for it in data.mission_items]
    finally:
        m.destroy()
