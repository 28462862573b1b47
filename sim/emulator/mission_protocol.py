"""The vehicle side of the MAVLink mission protocol (upload, download, clear, set current).

One :class:`MissionProtocol` per vehicle. It keeps the stored plans (mission, fence, rally),
runs at most one upload at a time and answers downloads statelessly: any MISSION_REQUEST(_INT)
for a stored item is answered at any time, so a ground station that never sends the final
MISSION_ACK (MAVProxy's ``wp list``) leaves nothing hanging. An upload replaces the stored plan
only when every item has arrived and passed validation; a stalled, cancelled or rejected upload
leaves the previous plan in place.

Timers are wall-clock seconds (the protocol runs at network speed whatever ``--speedup`` is).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sim.mavlink_enums import GLOBAL_FRAMES, MavCmd, MissionResult, MissionType
from sim.mission_item import MissionItem

__all__ = [
    "MissionProtocol",
    "validate_item",
    "GLOBAL_FRAMES",
    "NAV_COMMANDS",
    "SUPPORTED_COMMANDS",
]

log = logging.getLogger(__name__)

M = mavlink
MISSION_TYPES = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
#: the navigation commands with a position that the emulator flies (a subset of
#: :data:`sim.mavlink_enums.POSITION_COMMANDS`: no loiter turns, splines or VTOL)
FLOWN_POSITION_COMMANDS = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_LAND,
        MavCmd.NAV_TAKEOFF,
    }
)
NAV_COMMANDS = FLOWN_POSITION_COMMANDS | {MavCmd.NAV_RETURN_TO_LAUNCH}
#: commands the emulator flies or accepts (non-navigation ones are stepped over)
SUPPORTED_COMMANDS = NAV_COMMANDS | {
    MavCmd.DO_JUMP,
    MavCmd.DO_CHANGE_SPEED,
    MavCmd.NAV_DELAY,
    MavCmd.CONDITION_DELAY,
    MavCmd.CONDITION_YAW,
    MavCmd.DO_SET_ROI_LOCATION,
    MavCmd.DO_SET_ROI_NONE,
    MavCmd.DO_SET_SERVO,
    MavCmd.DO_LAND_START,
    MavCmd.DO_DIGICAM_CONTROL,
    MavCmd.DO_MOUNT_CONTROL,
    MavCmd.DO_GIMBAL_MANAGER_PITCHYAW,
    MavCmd.IMAGE_START_CAPTURE,
    MavCmd.IMAGE_STOP_CAPTURE,
    MavCmd.VIDEO_START_CAPTURE,
    MavCmd.VIDEO_STOP_CAPTURE,
    MavCmd.DO_SET_CAM_TRIGG_DIST,
}
FENCE_RALLY_COMMANDS = frozenset(
    {
        MavCmd.NAV_FENCE_RETURN_POINT,
        MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        MavCmd.NAV_FENCE_CIRCLE_INCLUSION,
        MavCmd.NAV_FENCE_CIRCLE_EXCLUSION,
        MavCmd.NAV_RALLY_POINT,
    }
)
_MAX_ALT_M = 10_000.0
_MIN_ALT_M = -1_000.0
#: after a successful upload, a re-sent last item (our ACK was lost) is ACKed again this long
_REACK_WINDOW_S = 5.0

Peer = tuple[int, int]  # (sysid, compid) of the ground station


def validate_item(item: MissionItem, *, mission_type: int, count: int) -> int:
    """MAV_MISSION_RESULT for one item: ``MAV_MISSION_ACCEPTED`` or the reason to reject it."""
    if mission_type != MissionType.MISSION:
        if item.command not in FENCE_RALLY_COMMANDS:
            return MissionResult.UNSUPPORTED
        return _check_position(item)
    if item.command not in SUPPORTED_COMMANDS:
        return MissionResult.UNSUPPORTED
    if item.command in FLOWN_POSITION_COMMANDS:
        if item.frame not in GLOBAL_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
        # takeoff and land may leave lat/lon at 0: "where the vehicle is"
        if not (
            item.command in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND) and item.x == 0 and item.y == 0
        ):
            code = _check_position(item)
            if code != MissionResult.ACCEPTED:
                return code
        elif not math.isfinite(item.z) or not _MIN_ALT_M <= item.z <= _MAX_ALT_M:
            return MissionResult.INVALID_PARAM7
        if item.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
            if not math.isfinite(item.param1) or item.param1 < 0:
                return MissionResult.INVALID_PARAM1  # hold / loiter time
        if item.command == MavCmd.NAV_WAYPOINT and (
            not math.isfinite(item.param2) or item.param2 < 0
        ):
            return MissionResult.INVALID_PARAM2  # acceptance radius
    if item.command == MavCmd.DO_JUMP:
        if (
            not math.isfinite(item.param1)
            or not 0 <= item.param1 < count
            or item.param1 == item.seq
        ):
            return MissionResult.INVALID_PARAM1
    if item.command == MavCmd.DO_CHANGE_SPEED and (
        not math.isfinite(item.param2) or item.param2 > 100
    ):
        return MissionResult.INVALID_PARAM2
    return MissionResult.ACCEPTED


def _check_position(item: MissionItem) -> int:
    if item.frame not in GLOBAL_FRAMES:
        return MissionResult.UNSUPPORTED_FRAME
    if not -900_000_000 <= item.x <= 900_000_000:
        return MissionResult.INVALID_PARAM5_X
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return MissionResult.INVALID_PARAM6_Y
    if not math.isfinite(item.z) or not _MIN_ALT_M <= item.z <= _MAX_ALT_M:
        return MissionResult.INVALID_PARAM7
    return MissionResult.ACCEPTED


def item_from_message(msg: mavlink.MAVLink_message) -> MissionItem | None:
    """Canonical item from MISSION_ITEM_INT or the legacy float MISSION_ITEM; ``None`` when a
    legacy lat/lon cannot be represented (NaN, inf)."""
    is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT
    if is_int:
        x, y = int(msg.x), int(msg.y)
    else:
        fx, fy = float(msg.x), float(msg.y)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            if msg.command in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND):
                fx, fy = 0.0, 0.0  # NaN lat/lon on takeoff/land: "here"
            elif msg.frame in GLOBAL_FRAMES and msg.command in FLOWN_POSITION_COMMANDS:
                return None
            else:
                fx, fy = 0.0, 0.0
        scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
        x, y = int(round(fx * scale)), int(round(fy * scale))
        x = max(-(2**31), min(2**31 - 1, x))
        y = max(-(2**31), min(2**31 - 1, y))
    return MissionItem(
        seq=int(msg.seq),
        frame=int(msg.frame),
        command=int(msg.command),
        current=int(msg.current),
        autocontinue=int(msg.autocontinue),
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=x,
        y=y,
        z=float(msg.z),
        mission_type=int(getattr(msg, "mission_type", 0)),
    )


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    use_int: bool
    items: list[MissionItem] = field(default_factory=list)
    last_request_s: float = 0.0
    retries: int = 0


@dataclass
class _Done:
    peer: Peer
    mission_type: int
    count: int
    at_s: float


class MissionProtocol:
    """Mission storage and transfers of one vehicle.

    :param send: sends one encoded-later message (a pymavlink message object) to the link.
    :param encoder: the vehicle's pymavlink ``MAVLink`` object (for ``*_encode`` helpers).
    :param on_mission_changed: called after a mission (type 0) upload or clear is committed.
    :param on_set_current: called with a new current seq (MISSION_SET_CURRENT).
    :param item_timeout_s: re-request an item after this long without an answer.
    :param max_retries: give up (MISSION_ACK OPERATION_CANCELLED) after this many re-requests.
    :param max_items: larger uploads are refused with NO_SPACE.
    :param legacy_requests: ask for items with MISSION_REQUEST (ArduPilot) instead of
        MISSION_REQUEST_INT (PX4).
    :param warn_outside_transfer: answer an item outside a transfer as PX4 does: STATUSTEXT
        "IGN MISSION_ITEM: No transfer" (through ``statustext``) and MISSION_ACK ``ERROR``.
    """

    def __init__(
        self,
        *,
        send: Callable[[mavlink.MAVLink_message], None],
        encoder: mavlink.MAVLink,
        on_mission_changed: Callable[[], None],
        on_set_current: Callable[[int], bool],
        item_timeout_s: float = 0.5,
        max_retries: int = 5,
        max_items: int = 1000,
        legacy_requests: bool = False,
        warn_outside_transfer: bool = False,
        statustext: Callable[[str], None] | None = None,
    ) -> None:
        self._send = send
        self._enc = encoder
        self._on_changed = on_mission_changed
        self._on_set_current = on_set_current
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.max_items = max_items
        self.legacy_requests = legacy_requests
        self.warn_outside_transfer = warn_outside_transfer
        self._statustext = statustext
        #: items that arrived outside a transfer and were not a re-sent last item (PX4 warns
        #: "IGN MISSION_ITEM: No transfer" for each)
        self.items_outside_transfer = 0
        self.plans: dict[int, tuple[MissionItem, ...]] = {t: () for t in MISSION_TYPES}
        self._upload: _Upload | None = None
        self._done: _Done | None = None
        #: uploads given up after the retry bound (a test hook and a health figure)
        self.timed_out_uploads = 0

    @property
    def mission(self) -> tuple[MissionItem, ...]:
        return self.plans[MissionType.MISSION]

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # -- messages from the ground station -------------------------------------------------
    def on_count(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in MISSION_TYPES:
            self._ack(peer, MissionResult.UNSUPPORTED, mtype)
            return
        up = self._upload
        if up is not None and up.peer != peer:
            log.info("mission upload from %s denied: %s is uploading", peer, up.peer)
            self._ack(peer, MissionResult.DENIED, mtype)
            return
        self._upload = None  # a new MISSION_COUNT from the same peer restarts its upload
        count = int(msg.count)
        if count > self.max_items:
            self._ack(peer, MissionResult.NO_SPACE, mtype)
            return
        if count == 0:
            self.plans[mtype] = ()
            self._ack(peer, MissionResult.ACCEPTED, mtype)
            if mtype == MissionType.MISSION:
                self._on_changed()
            return
        self._upload = _Upload(
            peer=peer, mission_type=mtype, count=count, use_int=not self.legacy_requests
        )
        self._request(self._upload, now_s)

    def on_item(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        up = self._upload
        if up is None:
            done = self._done
            if (
                done is not None
                and done.peer == peer
                and done.mission_type == mtype
                and int(msg.seq) == done.count - 1
                and now_s - done.at_s < _REACK_WINDOW_S
            ):
                self._ack(peer, MissionResult.ACCEPTED, mtype)  # our ACK was lost
                return
            self.items_outside_transfer += 1
            if self.warn_outside_transfer:
                if self._statustext is not None:
                    self._statustext("IGN MISSION_ITEM: No transfer")
                self._ack(peer, MissionResult.ERROR, mtype)
            return
        if up.peer != peer or up.mission_type != mtype:
            return
        seq = int(msg.seq)
        if seq != len(up.items):
            # a duplicate or an item from the future: ask again for the one we need
            self._request(up, now_s)
            return
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM:
            up.use_int = False  # a legacy client: keep asking it the legacy way
        item = item_from_message(msg)
        code = (
            MissionResult.INVALID_PARAM5_X
            if item is None
            else validate_item(item, mission_type=mtype, count=up.count)
        )
        if item is None or code != MissionResult.ACCEPTED:
            log.info("mission item %d rejected with MAV_MISSION_RESULT %d", seq, code)
            self._upload = None
            self._ack(peer, code, mtype)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request(up, now_s)
            return
        self.plans[mtype] = tuple(up.items)
        self._upload = None
        self._done = _Done(peer=peer, mission_type=mtype, count=up.count, at_s=now_s)
        self._ack(peer, MissionResult.ACCEPTED, mtype)
        if mtype == MissionType.MISSION:
            self._on_changed()

    def on_ack(self, msg: mavlink.MAVLink_message) -> None:
        """Any MISSION_ACK from the uploading peer ends (cancels) its upload; a download needs
        no cleanup."""
        up = self._upload
        if up is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == up.peer:
            log.info("mission upload cancelled by the ground station (MISSION_ACK %d)", msg.type)
            self._upload = None

    def on_request_list(self, msg: mavlink.MAVLink_message) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in MISSION_TYPES:
            self._ack(peer, MissionResult.UNSUPPORTED, mtype)
            return
        self._send(self._enc.mission_count_encode(peer[0], peer[1], len(self.plans[mtype]), mtype))

    def on_request(self, msg: mavlink.MAVLink_message) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in MISSION_TYPES:
            self._ack(peer, MissionResult.UNSUPPORTED, mtype)
            return
        items = self.plans[mtype]
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._ack(peer, MissionResult.INVALID_SEQUENCE, mtype)
            return
        it = items[seq]
        x: float
        y: float
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT:
            encode, x, y = self._enc.mission_item_int_encode, it.x, it.y
        else:  # legacy MISSION_ITEM: float degrees
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1.0
            encode, x, y = self._enc.mission_item_encode, it.x * scale, it.y * scale
        out = encode(
            peer[0], peer[1], it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, x, y, it.z, mtype,
        )  # fmt: skip
        self._send(out)

    def on_clear_all(self, msg: mavlink.MAVLink_message) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype == MissionType.ALL:
            types: tuple[int, ...] = MISSION_TYPES
        elif mtype in MISSION_TYPES:
            types = (mtype,)
        else:
            self._ack(peer, MissionResult.UNSUPPORTED, mtype)
            return
        if self._upload is not None and self._upload.mission_type in types:
            self._upload = None
        for t in types:
            self.plans[t] = ()
        self._ack(peer, MissionResult.ACCEPTED, mtype)
        if MissionType.MISSION in types:
            self._on_changed()

    def on_set_current(self, msg: mavlink.MAVLink_message) -> None:
        self._on_set_current(int(msg.seq))

    # -- timers ---------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        up = self._upload
        if up is None or now_s - up.last_request_s < self.item_timeout_s:
            return
        if up.retries >= self.max_retries:
            log.info(
                "mission upload from %s stalled at item %d/%d; cancelled, old plan kept",
                up.peer,
                len(up.items),
                up.count,
            )
            self._upload = None
            self.timed_out_uploads += 1
            self._ack(up.peer, MissionResult.OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        self._request(up, now_s)

    # -- helpers --------------------------------------------------------------------------
    def _request(self, up: _Upload, now_s: float) -> None:
        seq = len(up.items)
        sys_, comp = up.peer
        if up.use_int:
            self._send(self._enc.mission_request_int_encode(sys_, comp, seq, up.mission_type))
        else:
            self._send(self._enc.mission_request_encode(sys_, comp, seq, up.mission_type))
        up.last_request_s = now_s

    def _ack(self, peer: Peer, code: int, mtype: int) -> None:
        self._send(self._enc.mission_ack_encode(peer[0], peer[1], code, mtype))
