"""Public value types of the emulator: faults, vehicle snapshots, errors (and, re-exported from
:mod:`sim.mavlink_enums`, the one MAVLink vocabulary, the flight modes and landed states).

Nothing here touches sockets or the event loop, so the bridge and the service can import these
types cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, StrEnum

from sim.errors import SwarmplanError
from sim.mavlink_enums import FlightMode, LandedState, Px4AutoSubMode, Px4MainMode
from sim.mission_item import MissionItem

__all__ = [
    "EmulatorError",
    "UnknownVehicleError",
    "EmulatorNotRunningError",
    "SigningKeyError",
    "Px4MainMode",
    "Px4AutoSubMode",
    "FlightMode",
    "LandedState",
    "VehiclePhase",
    "MissionEndAction",
    "Kinematics",
    "LinkDirection",
    "Fault",
    "LinkCounters",
    "VehicleSnapshot",
    "MissionItem",
]


class EmulatorError(SwarmplanError):
    """Any error of the emulator; ``sysid`` names the vehicle where one is concerned."""

    def __init__(self, message: str, *, sysid: int | None = None) -> None:
        self.sysid = sysid
        where = f"vehicle {sysid}: " if sysid is not None else ""
        super().__init__(f"emulator: {where}{message}")


class UnknownVehicleError(EmulatorError, KeyError):
    """No vehicle with that sysid was ever part of the swarm."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class EmulatorNotRunningError(EmulatorError):
    """A run-time call (``add_vehicle``, ``kill``, ...) before ``start()`` or after ``stop()``."""


class SigningKeyError(EmulatorError, ValueError):
    """A signing key that is not 32 bytes (or a key file that cannot be read)."""


class VehiclePhase(Enum):
    """Whether a vehicle is part of the swarm."""

    ACTIVE = "active"  #: on the link, flying or ready
    RECHARGING = "recharging"  #: landed after a low-battery failsafe; off the link until recharged
    LEFT = "left"  #: landed after a low-battery failsafe with no recharge configured
    KILLED = "killed"  #: removed by ``kill()``; never comes back


class Kinematics(StrEnum):
    """How the emulated vehicles fly between targets."""

    POINT = "point"  #: the paper's point mass: constant speeds, no acceleration
    FIRMWARE = "firmware"  #: the personality's default speed, acceleration, climb and radius


class MissionEndAction(Enum):
    """What a vehicle does after the last mission item (unless that item already landed it)."""

    RTL = "rtl"
    LAND = "land"
    HOLD = "hold"


class LinkDirection(Enum):
    """Which way a link fault acts, seen from the vehicle."""

    BOTH = "both"
    UPLINK = "uplink"  #: ground station -> vehicle
    DOWNLINK = "downlink"  #: vehicle -> ground station


@dataclass(frozen=True)
class Fault:
    """A fault to inject into one vehicle (or all, with ``sysid=None``).

    ``inject`` *replaces* the vehicle's link impairment (loss, duplication, reordering) with
    this fault's values, so ``Fault()`` (or :meth:`clear`) heals the link. Link timers are
    wall-clock seconds; the battery is simulated.

    :param packet_loss_pct: share of datagrams dropped, 0-100.
    :param duplicate_pct: share of datagrams delivered twice, 0-100.
    :param reorder_pct: share of datagrams held back and delivered after the next one, 0-100.
    :param corrupt_pct: share of datagrams mangled, 0-100: one byte flipped (a bad CRC), the
        tail cut off (a truncated frame) or garbage bytes put in front, chosen at random.
    :param link_cut_s: drop every datagram for this many wall-clock seconds (0: no cut).
    :param battery_fraction: set the remaining charge to this share of ``battery_j``
        (a battery failure); below ``low_battery_fraction`` the failsafe returns it to launch,
        at 0 it lands where it is. ``None``: battery untouched.
    :param direction: which way loss, duplication, reordering and the cut act.
    :param duration_s: wall-clock seconds after which loss/duplication/reordering end by
        themselves (``None``: until replaced).
    """

    packet_loss_pct: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    corrupt_pct: float = 0.0
    link_cut_s: float = 0.0
    battery_fraction: float | None = None
    direction: LinkDirection = LinkDirection.BOTH
    duration_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("packet_loss_pct", "duplicate_pct", "reorder_pct", "corrupt_pct"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise EmulatorError(f"Fault.{name}: {v} is outside 0..100 (a percentage)")
        if self.link_cut_s < 0:
            raise EmulatorError(
                f"Fault.link_cut_s: {self.link_cut_s} is negative; give seconds >= 0"
            )
        if self.battery_fraction is not None and not 0.0 <= self.battery_fraction <= 1.0:
            raise EmulatorError(f"Fault.battery_fraction: {self.battery_fraction} is outside 0..1")
        if self.duration_s is not None and self.duration_s <= 0:
            raise EmulatorError(f"Fault.duration_s: {self.duration_s} must be > 0 or None")

    # -- convenience constructors ---------------------------------------------------------
    @classmethod
    def packet_loss(
        cls,
        pct: float,
        *,
        direction: LinkDirection = LinkDirection.BOTH,
        duration_s: float | None = None,
    ) -> Fault:
        return cls(packet_loss_pct=pct, direction=direction, duration_s=duration_s)

    @classmethod
    def duplication(cls, pct: float, *, duration_s: float | None = None) -> Fault:
        return cls(duplicate_pct=pct, duration_s=duration_s)

    @classmethod
    def reordering(cls, pct: float, *, duration_s: float | None = None) -> Fault:
        return cls(reorder_pct=pct, duration_s=duration_s)

    @classmethod
    def corruption(
        cls,
        pct: float,
        *,
        direction: LinkDirection = LinkDirection.DOWNLINK,
        duration_s: float | None = None,
    ) -> Fault:
        return cls(corrupt_pct=pct, direction=direction, duration_s=duration_s)

    @classmethod
    def link_cut(cls, seconds: float, *, direction: LinkDirection = LinkDirection.BOTH) -> Fault:
        return cls(link_cut_s=seconds, direction=direction)

    @classmethod
    def battery_failure(cls, remaining_fraction: float = 0.0) -> Fault:
        return cls(battery_fraction=remaining_fraction)

    @classmethod
    def clear(cls) -> Fault:
        return cls()


@dataclass
class LinkCounters:
    """Per-vehicle packet counters (received side unless named ``tx_``)."""

    rx_datagrams: int = 0
    rx_packets: int = 0  #: frames decoded and acted on
    garbage_bytes: int = 0  #: bytes skipped while looking for a frame start
    truncated_frames: int = 0  #: a frame whose declared length runs past the datagram
    bad_crc: int = 0
    unknown_msgid: int = 0
    unsigned: int = 0  #: dropped: signing on, packet not signed
    forged: int = 0  #: dropped: signature does not match the key
    replayed: int = 0  #: dropped: timestamp not newer than the last from that stream, or too old
    not_for_us: int = 0  #: decoded but addressed to another system
    bad_fields: int = 0  #: decoded but with values that cannot be used (NaN seq, ...)
    fault_dropped_rx: int = 0
    tx_packets: int = 0
    fault_dropped_tx: int = 0


@dataclass(frozen=True)
class VehicleSnapshot:
    """A consistent copy of one vehicle's state, taken on the emulator's loop."""

    sysid: int
    phase: VehiclePhase
    port: int
    lat_deg: float
    lon_deg: float
    relative_altitude_m: float
    home_lat_deg: float
    home_lon_deg: float
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    battery_fraction: float
    battery_used_j: float
    mission_items: tuple[MissionItem, ...]
    current_seq: int
    reached_seqs: tuple[int, ...]
    mission_finished: bool
    gcs_link_lost: bool
    sim_time_s: float
    counters: LinkCounters = field(default_factory=LinkCounters)

    @property
    def alive(self) -> bool:
        """On the link now (sends heartbeats)."""
        return self.phase is VehiclePhase.ACTIVE

    @property
    def landed(self) -> bool:
        return self.landed_state is LandedState.ON_GROUND
