"""Errors of the ground-station bridge.

Every error derives from :class:`sim.errors.SwarmplanError` (the CLI prints it as one line) and
carries where it came from: the vehicle's ``sysid``, the mission ``item`` (seq) where one is
involved, and the protocol's result code. A rejected mission transfer raises the subclass of
:class:`MissionResultError` that matches its ``MAV_MISSION_RESULT`` (see
:func:`mission_result_error`); a command refused raises :class:`CommandDeniedError`; a peer that
stays silent past the protocol's timeouts and retries raises a :class:`BridgeTimeoutError`.
"""

from __future__ import annotations

from enum import IntEnum

from sim.errors import SwarmplanError
from sim.mavlink_enums import CommandResult, MissionResult


def _known(enum: type[IntEnum], code: int) -> tuple[IntEnum | int, str]:
    """``(member, its name)`` for a known result code, ``(code, "code N")`` for an unknown one."""
    try:
        member = enum(code)
    except ValueError:
        return code, f"code {code}"
    return member, member.name


__all__ = [
    "BridgeError",
    "MissionSetCurrentError",
    "NotReadyError",
    "ConfigError",
    "ConnectionUrlError",
    "MissionValidationError",
    "MissionFileError",
    "UnsafeMissionError",
    "PlanJsonError",
    "MissionResult",
    "MissionResultError",
    "MissionGenericError",
    "MissionUnsupportedFrameError",
    "MissionUnsupportedError",
    "MissionNoSpaceError",
    "MissionInvalidError",
    "MissionInvalidParamError",
    "MissionInvalidSequenceError",
    "MissionDeniedError",
    "MissionCancelledError",
    "mission_result_error",
    "CommandResult",
    "CommandDeniedError",
    "BridgeTimeoutError",
    "MissionTimeoutError",
    "CommandTimeoutError",
    "VehicleNotFoundError",
    "LinkClosedError",
]


class BridgeError(SwarmplanError):
    """Base of every bridge error.

    :param message: one line for a person.
    :param sysid: the vehicle concerned, if any.
    :param item: the mission item (seq) concerned, if any.
    """

    def __init__(self, message: str, *, sysid: int | None = None, item: int | None = None) -> None:
        super().__init__(message)
        self.sysid = sysid
        self.item = item


class ConfigError(BridgeError, ValueError):
    """A bad option: the message names the flag or field, the bad value and the fix."""


class ConnectionUrlError(ConfigError):
    """A connection URL that cannot be parsed."""


class MissionValidationError(BridgeError, ValueError):
    """A mission that must not be sent: each problem names the item (seq) and the field."""

    def __init__(self, problems: list[str], *, sysid: int | None = None) -> None:
        self.problems = list(problems)
        super().__init__("invalid mission: " + "; ".join(self.problems), sysid=sysid)


class UnsafeMissionError(BridgeError, ValueError):
    """A mission that leaves the area's fence (plus its margin) or goes too far from the
    vehicle's home: each problem names the item (seq), where it is and the limit it breaks;
    ``item`` is the first such seq."""

    def __init__(
        self, problems: list[str], *, sysid: int | None = None, item: int | None = None
    ) -> None:
        self.problems = list(problems)
        super().__init__("unsafe mission: " + "; ".join(self.problems), sysid=sysid, item=item)


class MissionFileError(BridgeError, ValueError):
    """A ``.plan`` or ``.waypoints`` file that cannot be read; names the file and line/field."""


class PlanJsonError(BridgeError, ValueError):
    """Plan JSON (``swarmplan plan --json``) that lacks a field or has a bad value."""


# ---- mission results -------------------------------------------------------------------------


class MissionResultError(BridgeError):
    """A vehicle answered a mission transfer with an error ``MISSION_ACK``.

    :param sysid: the vehicle.
    :param item: the last item (seq) exchanged when the error came, ``None`` before any item.
    :param result: the ``MAV_MISSION_RESULT`` code (kept as an int if unknown to the enum).
    :param operation: ``"upload"``, ``"download"`` or ``"clear"``.
    """

    def __init__(self, *, sysid: int, item: int | None, result: int, operation: str) -> None:
        self.result: MissionResult | int
        self.result, name = _known(MissionResult, result)
        self.operation = operation
        where = f"item {item}" if item is not None else "the handshake"
        super().__init__(
            f"vehicle {sysid} rejected the mission {operation} at {where}: MAV_MISSION_{name} ({result})",
            sysid=sysid,
            item=item,
        )


class MissionGenericError(MissionResultError):
    """MAV_MISSION_ERROR (1)."""


class MissionUnsupportedFrameError(MissionResultError):
    """MAV_MISSION_UNSUPPORTED_FRAME (2)."""


class MissionUnsupportedError(MissionResultError):
    """MAV_MISSION_UNSUPPORTED (3): a command the vehicle does not support."""


class MissionNoSpaceError(MissionResultError):
    """MAV_MISSION_NO_SPACE (4): the mission is longer than the vehicle stores."""


class MissionInvalidError(MissionResultError):
    """MAV_MISSION_INVALID (5)."""


class MissionInvalidParamError(MissionResultError):
    """MAV_MISSION_INVALID_PARAM1..7 (6-12); :attr:`param_index` is 1..7."""

    @property
    def param_index(self) -> int:
        return int(self.result) - MissionResult.INVALID_PARAM1 + 1


class MissionInvalidSequenceError(MissionResultError):
    """MAV_MISSION_INVALID_SEQUENCE (13): an item out of sequence."""


class MissionDeniedError(MissionResultError):
    """MAV_MISSION_DENIED (14): e.g. another system is uploading."""


class MissionCancelledError(MissionResultError):
    """MAV_MISSION_OPERATION_CANCELLED (15): the vehicle cancelled (its own timeout)."""


_RESULT_CLASSES: dict[int, type[MissionResultError]] = {
    MissionResult.ERROR: MissionGenericError,
    MissionResult.UNSUPPORTED_FRAME: MissionUnsupportedFrameError,
    MissionResult.UNSUPPORTED: MissionUnsupportedError,
    MissionResult.NO_SPACE: MissionNoSpaceError,
    MissionResult.INVALID: MissionInvalidError,
    **{
        code: MissionInvalidParamError
        for code in range(MissionResult.INVALID_PARAM1, MissionResult.INVALID_PARAM7 + 1)
    },
    MissionResult.INVALID_SEQUENCE: MissionInvalidSequenceError,
    MissionResult.DENIED: MissionDeniedError,
    MissionResult.OPERATION_CANCELLED: MissionCancelledError,
}


def mission_result_error(
    *, sysid: int, item: int | None, result: int, operation: str
) -> MissionResultError:
    """The typed error for an error ``MISSION_ACK`` (unknown codes give the base class)."""
    cls = _RESULT_CLASSES.get(int(result), MissionResultError)
    return cls(sysid=sysid, item=item, result=result, operation=operation)


# ---- commands --------------------------------------------------------------------------------


class CommandDeniedError(BridgeError):
    """A ``COMMAND_ACK`` other than ACCEPTED.

    :param sysid: the vehicle. :param command: the ``MAV_CMD`` number.
    :param result: the ``MAV_RESULT``. :param params: the command's p1..p7 as sent.
    """

    def __init__(
        self, *, sysid: int, command: int, result: int, params: tuple[float, ...] = ()
    ) -> None:
        self.result: CommandResult | int
        self.result, name = _known(CommandResult, result)
        self.command = command
        self.params = params
        super().__init__(
            f"vehicle {sysid} refused command {command}: MAV_RESULT_{name} ({result})", sysid=sysid
        )


# ---- timeouts and links ----------------------------------------------------------------------


class BridgeTimeoutError(BridgeError, TimeoutError):
    """A peer stayed silent past the timeout and every retry.

    :param elapsed_s: how long the operation waited in all.
    :param retries: how many times the last message was resent.
    """

    def __init__(
        self,
        message: str,
        *,
        sysid: int | None,
        item: int | None = None,
        elapsed_s: float = 0.0,
        retries: int = 0,
    ) -> None:
        super().__init__(message, sysid=sysid, item=item)
        self.elapsed_s = elapsed_s
        self.retries = retries


class MissionTimeoutError(BridgeTimeoutError):
    """A mission upload, download or clear timed out (``item`` is the seq waited on)."""


class CommandTimeoutError(BridgeTimeoutError):
    """No ``COMMAND_ACK`` came for a command (``command`` is the ``MAV_CMD`` number)."""

    def __init__(
        self, message: str, *, sysid: int, command: int, elapsed_s: float = 0.0, retries: int = 0
    ) -> None:
        super().__init__(message, sysid=sysid, elapsed_s=elapsed_s, retries=retries)
        self.command = command


class MissionSetCurrentError(BridgeTimeoutError):
    """A vehicle did not confirm (MISSION_CURRENT) the current item it was set to."""

    def __init__(
        self, message: str, *, sysid: int, seq: int, elapsed_s: float = 0.0, retries: int = 0
    ) -> None:
        super().__init__(message, sysid=sysid, item=seq, elapsed_s=elapsed_s, retries=retries)
        self.seq = seq


class NotReadyError(BridgeTimeoutError):
    """A vehicle did not become ready to arm (or refused every arm) within the bound;
    ``reason`` is what it last said."""

    def __init__(
        self,
        message: str,
        *,
        sysid: int,
        reason: str | None,
        elapsed_s: float = 0.0,
        retries: int = 0,
    ) -> None:
        super().__init__(message, sysid=sysid, elapsed_s=elapsed_s, retries=retries)
        self.reason = reason


class VehicleNotFoundError(BridgeError, LookupError):
    """No heartbeat from the sysid on this link (within the wait, if one was given)."""


class LinkClosedError(BridgeError):
    """The ground station was closed, or never started, when an operation needed its link."""
