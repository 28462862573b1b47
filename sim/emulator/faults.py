"""Link impairment of one vehicle: loss, duplication, reordering and cuts, per direction.

All random draws come from the swarm's one seeded ``np.random.Generator``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.emulator.types import Fault, LinkDirection

__all__ = ["LinkImpairment"]

#: a datagram held back for reordering is let go after this long even if nothing follows it
REORDER_MAX_HOLD_S = 0.2


@dataclass
class _Held:
    payload: tuple
    since_s: float


class _OneWay:
    def __init__(self) -> None:
        self.loss = 0.0
        self.dup = 0.0
        self.reorder = 0.0
        self.corrupt = 0.0
        self.until_s: float | None = None
        self.cut_until_s = 0.0
        self.held: _Held | None = None

    def clean(self) -> bool:
        return (
            self.loss == 0.0
            and self.dup == 0.0
            and self.reorder == 0.0
            and self.corrupt == 0.0
            and self.held is None
        )


class LinkImpairment:
    """Decides what happens to each datagram; ``deliver`` is called 0, 1 or 2 times."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._up = _OneWay()
        self._down = _OneWay()

    def apply(self, fault: Fault, now_s: float) -> None:
        ways = {
            LinkDirection.BOTH: (self._up, self._down),
            LinkDirection.UPLINK: (self._up,),
            LinkDirection.DOWNLINK: (self._down,),
        }[fault.direction]
        for w in ways:
            w.loss = fault.packet_loss_pct / 100.0
            w.dup = fault.duplicate_pct / 100.0
            w.reorder = fault.reorder_pct / 100.0
            w.corrupt = fault.corrupt_pct / 100.0
            w.until_s = None if fault.duration_s is None else now_s + fault.duration_s
            if fault.link_cut_s > 0:
                w.cut_until_s = max(w.cut_until_s, now_s + fault.link_cut_s)

    def cut(self, now_s: float) -> bool:
        """True while the link is cut both ways (the vehicle hears nothing)."""
        return now_s < self._up.cut_until_s

    def uplink(self, payload: tuple, now_s: float, deliver: Callable[..., None]) -> bool:
        """Pass one received datagram; False when it was dropped."""
        return self._pass(self._up, payload, now_s, deliver)

    def downlink(self, payload: tuple, now_s: float, deliver: Callable[..., None]) -> bool:
        return self._pass(self._down, payload, now_s, deliver)

    def flush(
        self, now_s: float, deliver_up: Callable[..., None], deliver_down: Callable[..., None]
    ) -> None:
        """Expire timed faults; let go of datagrams held too long for reordering."""
        for w, deliver in ((self._up, deliver_up), (self._down, deliver_down)):
            if w.until_s is not None and now_s >= w.until_s:
                w.loss = w.dup = w.reorder = w.corrupt = 0.0
                w.until_s = None
            if w.held is not None and now_s - w.held.since_s >= REORDER_MAX_HOLD_S:
                held, w.held = w.held, None
                deliver(*held.payload)

    def _mangle(self, data: bytes) -> bytes:
        """One of: a flipped byte past the header (bad CRC), a cut tail, garbage in front."""
        kind = int(self._rng.integers(3))
        if kind == 0 and len(data) > 12:
            buf = bytearray(data)
            i = int(self._rng.integers(10, len(buf)))
            buf[i] ^= 0xFF
            return bytes(buf)
        if kind == 1 and len(data) > 2:
            return data[: int(self._rng.integers(1, len(data)))]
        return (
            bytes(self._rng.integers(0, 256, size=int(self._rng.integers(1, 16)), dtype=np.uint8))
            + data
        )

    def _pass(self, w: _OneWay, payload: tuple, now_s: float, deliver: Callable[..., None]) -> bool:
        if now_s < w.cut_until_s:
            return False
        if w.clean():
            deliver(*payload)
            return True
        if w.loss > 0 and self._rng.random() < w.loss:
            return False
        if w.corrupt > 0 and self._rng.random() < w.corrupt:
            payload = (self._mangle(payload[0]),) + tuple(payload[1:])
        if w.reorder > 0 and w.held is None and self._rng.random() < w.reorder:
            w.held = _Held(payload, now_s)
            return True
        deliver(*payload)
        if w.dup > 0 and self._rng.random() < w.dup:
            deliver(*payload)
        if w.held is not None:
            held, w.held = w.held, None
            deliver(*held.payload)
        return True
