"""Connection URLs and the byte transports under a ground station (asyncio, stdlib only).

=================================  ==========================================================
URL                                meaning
=================================  ==========================================================
``udpin://0.0.0.0:14550``          listen on a UDP port; vehicles send to it; every vehicle
``udpin:0.0.0.0:14550``            is answered at the address it sends from (one per sysid)
``udp://:14550``                   MAVSDK's deprecated spelling of ``udpin``
``udpout://HOST:PORT``             send to HOST:PORT from an ephemeral port
``udpout:HOST:PORT``
``tcpout://HOST:PORT``             connect to a TCP server (ArduPilot SITL: 5760 + 10 i)
``tcp://HOST:PORT``, ``tcp:H:P``
``tcpin://HOST:PORT``              accept TCP clients (each one a peer)
``serial:///dev/ttyUSB0:57600``    a serial port, raw 8N1 at the baud rate (termios)
``serial:/dev/ttyUSB0:57600``
``/dev/ttyUSB0:57600``             pymavlink's bare device (``,`` also separates the baud)
=================================  ==========================================================

pymavlink's own ``mavutil`` connections are blocking and its ``udpin`` writes every packet to
every peer it has heard; these transports are non-blocking and let the ground station answer
each vehicle at its own address.
"""

from __future__ import annotations

import asyncio
import logging
import os
import re
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from mavlink_bridge.errors import ConnectionUrlError, LinkClosedError

__all__ = ["LinkKind", "Endpoint", "parse_url", "Transport", "open_transport"]

log = logging.getLogger(__name__)


class LinkKind(StrEnum):
    UDP_IN = "udpin"
    UDP_OUT = "udpout"
    TCP_OUT = "tcpout"
    TCP_IN = "tcpin"
    SERIAL = "serial"


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL."""

    kind: LinkKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def url(self) -> str:
        if self.kind is LinkKind.SERIAL:
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind.value}://{self.host}:{self.port}"


_SCHEMES = {
    "udpin": LinkKind.UDP_IN,
    "udp": LinkKind.UDP_IN,
    "udpout": LinkKind.UDP_OUT,
    "tcpout": LinkKind.TCP_OUT,
    "tcp": LinkKind.TCP_OUT,
    "tcpin": LinkKind.TCP_IN,
    "serial": LinkKind.SERIAL,
}
_FIX = (
    "give e.g. udpin://0.0.0.0:14550, udpout://HOST:PORT, tcpout://HOST:PORT or "
    "serial:///dev/ttyUSB0:57600"
)


def parse_url(url: str) -> Endpoint:
    """Parse a MAVSDK- or pymavlink-style connection URL (see the module docstring)."""
    text = url.strip()
    if text.startswith("/dev/") or text.startswith("COM"):
        text = "serial:" + text
    m = re.fullmatch(r"([a-z]+):(//)?(.*)", text)
    if m is None or m.group(1) not in _SCHEMES:
        raise ConnectionUrlError(f"--connect: {url!r} has no known scheme; {_FIX}")
    kind = _SCHEMES[m.group(1)]
    rest = m.group(3)
    if kind is LinkKind.SERIAL:
        dev, sep, baud = rest.replace(",", ":").rpartition(":")
        if not sep:
            dev, baud = rest, "57600"
        if not dev or not baud.isdigit() or int(baud) <= 0:
            raise ConnectionUrlError(f"--connect: {url!r}: serial needs DEVICE:BAUD; {_FIX}")
        return Endpoint(kind=kind, device=dev, baud=int(baud))
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConnectionUrlError(
            f"--connect: {url!r}: needs HOST:PORT with a port 0..65535; {_FIX}"
        )
    host = host.strip("[]")
    if kind in (LinkKind.UDP_IN, LinkKind.TCP_IN):
        host = host or "0.0.0.0"
    elif not host:
        raise ConnectionUrlError(f"--connect: {url!r}: {kind.value} needs the remote host; {_FIX}")
    if kind in (LinkKind.UDP_OUT, LinkKind.TCP_OUT) and int(port) == 0:
        raise ConnectionUrlError(
            f"--connect: {url!r}: {kind.value} needs the remote port (not 0); {_FIX}"
        )
    return Endpoint(kind=kind, host=host, port=int(port))


OnData = Callable[[bytes, Any], None]


class Transport:
    """Bytes in and out. ``peer`` keys are opaque: a UDP address, a TCP client, or ``"link"``."""

    endpoint: Endpoint
    #: whether each ``on_data`` call carries whole MAVLink frames (UDP) rather than a stream
    datagrams: bool = False

    async def open(self, on_data: OnData) -> None:
        raise NotImplementedError

    def send_to(self, data: bytes, peer: Any) -> None:
        """Send to one peer (a connected transport ignores ``peer``)."""
        raise NotImplementedError

    def broadcast(self, data: bytes) -> None:
        """Send to every admitted peer (a connected transport: its one peer)."""
        raise NotImplementedError

    def poll(self) -> None:
        """Read what is waiting now, without waiting for the event loop's turn (a stream
        transport: nothing to do, its reader runs as data comes)."""

    #: datagrams the kernel dropped for a full receive buffer (where the OS tells)
    kernel_dropped: int = 0

    def admit(self, peer: Any) -> None:
        """Make ``peer`` a target of :meth:`broadcast` (a connected transport: nothing to do)."""

    def forget(self, peer: Any) -> None:
        """``peer`` is no longer a target of :meth:`broadcast`."""

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    async def close(self) -> None:
        raise NotImplementedError


#: UDP receive buffer asked for: a swarm's telemetry arrives in bursts (every vehicle ticks at
#: once) and the default buffer (about 200 small datagrams) overflows at 100 vehicles x 10 Hz.
#: The kernel caps it at ``net.core.rmem_max``.
UDP_RECEIVE_BUFFER_BYTES = 4 << 20
#: datagrams read per wake-up of the event loop at most (then other callbacks get their turn)
UDP_DRAIN_MAX = 256
_UDP_MAX_BYTES = 65535
#: Linux's SO_RXQ_OVFL (the kernel's count of datagrams dropped for a full buffer, given with
#: each datagram); Python's socket module does not name it
_SO_RXQ_OVFL: int | None = getattr(
    socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None
)
_ANC_BYTES = socket.CMSG_SPACE(4) if hasattr(socket, "CMSG_SPACE") else 0


class UdpTransport(Transport):
    """``udpin`` (bind, answer peers where they send from) or ``udpout`` (fixed remote).

    A received datagram registers nothing: :meth:`broadcast` reaches only the peers the ground
    station has :meth:`admit` ted (the pinned address of each admitted vehicle), so a stranger's
    datagram -- one byte or a forged heartbeat -- never makes its sender a target. The socket is
    read with ``loop.add_reader`` and drained (at most :data:`UDP_DRAIN_MAX` datagrams a wake-up),
    which costs far less per datagram than one ``datagram_received`` call per event-loop turn: a
    flood of garbage is read and counted quickly, so the vehicles' heartbeats are not left
    waiting in the kernel buffer.
    """

    datagrams = True

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._peers: dict[Any, None] = {}
        self._on_data: OnData | None = None
        self._remote = (endpoint.host, endpoint.port) if endpoint.kind is LinkKind.UDP_OUT else None
        #: datagrams not sent because the socket's send buffer was full
        self.send_dropped = 0

    async def open(self, on_data: OnData) -> None:
        self._on_data = on_data
        loop = asyncio.get_running_loop()
        local = (self.endpoint.host, self.endpoint.port) if self._remote is None else ("0.0.0.0", 0)
        try:
            infos = await loop.getaddrinfo(
                local[0], local[1], type=socket.SOCK_DGRAM, proto=socket.IPPROTO_UDP
            )
            family, _, _, _, addr = infos[0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
            try:
                sock.setblocking(False)
                sock.bind(addr)
            except OSError:
                sock.close()
                raise
        except OSError as err:
            raise ConnectionUrlError(
                f"--connect: cannot bind UDP {local[0]}:{local[1]}: "
                f"{getattr(err, 'strerror', None) or err}; choose a free port or another address"
            ) from None
        self._sock = sock
        self._loop = loop
        if self._remote is not None:
            self._peers[self._remote] = None
        self._grow_receive_buffer(UDP_RECEIVE_BUFFER_BYTES)
        self._ovfl = False
        if _SO_RXQ_OVFL is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                self._ovfl = True
            except OSError:
                pass
        loop.add_reader(sock.fileno(), self._readable)

    def _grow_receive_buffer(self, size: int) -> None:
        if self._sock is None:
            return
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        except OSError as err:
            log.warning("could not grow the UDP receive buffer to %d bytes: %s", size, err)

    def _readable(self) -> None:
        self._drain()

    def _drain(self) -> int:
        """Read up to :data:`UDP_DRAIN_MAX` datagrams; returns how many were read."""
        sock = self._sock
        on_data = self._on_data
        if sock is None or on_data is None:
            return 0
        remote = self._remote
        ovfl = self._ovfl
        for n in range(UDP_DRAIN_MAX):
            try:
                if ovfl:
                    data, anc, _flags, addr = sock.recvmsg(_UDP_MAX_BYTES, _ANC_BYTES)
                    for level, kind, value in anc:
                        if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(value) >= 4:
                            self.kernel_dropped = int.from_bytes(value[:4], sys.byteorder)
                else:
                    data, addr = sock.recvfrom(_UDP_MAX_BYTES)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError as err:  # ICMP port unreachable and the like
                log.debug("udp receive error: %s", err)
                return n
            on_data(data, addr if remote is None else remote)
        return UDP_DRAIN_MAX

    def poll(self) -> None:
        """Drain the socket now (bounded: 8 x :data:`UDP_DRAIN_MAX` datagrams)."""
        for _ in range(8):
            if self._drain() < UDP_DRAIN_MAX:
                return

    def admit(self, peer: Any) -> None:
        """Make ``peer`` a target of :meth:`broadcast` (an admitted vehicle's address)."""
        self._peers[peer] = None

    def forget(self, peer: Any) -> None:
        if peer != self._remote:
            self._peers.pop(peer, None)

    @property
    def peers(self) -> list[Any]:
        """The broadcast targets."""
        return list(self._peers)

    def send_to(self, data: bytes, peer: Any) -> None:
        if self._sock is None:
            raise LinkClosedError("the link is closed")
        try:
            self._sock.sendto(data, self._remote or peer)
        except (BlockingIOError, InterruptedError):
            self.send_dropped += 1
        except OSError as err:  # an unreachable peer must not break the link
            log.debug("udp send to %s failed: %s", peer, err)

    def broadcast(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkClosedError("the link is closed")
        for p in list(self._peers):
            self.send_to(data, p)

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._sock is None:
            return None
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    async def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(sock.fileno())
            sock.close()


class TcpTransport(Transport):
    """``tcpout`` (one connection) or ``tcpin`` (a server; each client a peer)."""

    def __init__(self, endpoint: Endpoint, *, connect_timeout_s: float = 5.0) -> None:
        self.endpoint = endpoint
        self._writers: dict[Any, asyncio.StreamWriter] = {}
        self._tasks: set[asyncio.Task] = set()
        self._server: asyncio.base_events.Server | None = None
        self._connect_timeout_s = connect_timeout_s
        self._on_data: OnData | None = None
        self._admitted: set[Any] = {"link"}

    async def open(self, on_data: OnData) -> None:
        self._on_data = on_data
        ep = self.endpoint
        try:
            if ep.kind is LinkKind.TCP_OUT:
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(ep.host, ep.port), self._connect_timeout_s
                )
                self._add(reader, writer, "link")
            else:
                self._server = await asyncio.start_server(self._client, ep.host, ep.port)
        except (OSError, TimeoutError) as err:
            raise ConnectionUrlError(
                f"--connect: cannot open TCP {ep.host}:{ep.port}: "
                f"{getattr(err, 'strerror', None) or err or 'timed out'}; is the vehicle or SITL running?"
            ) from None

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._add(reader, writer, writer.get_extra_info("peername"))

    def _add(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: Any) -> None:
        self._writers[peer] = writer
        task = asyncio.get_running_loop().create_task(self._read(reader, peer))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _read(self, reader: asyncio.StreamReader, peer: Any) -> None:
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                self._on_data(data, peer)  # type: ignore[misc]
        except (ConnectionError, OSError) as err:
            log.info("tcp peer %s: %s", peer, err)
        finally:
            w = self._writers.pop(peer, None)
            if w is not None:
                w.close()

    def send_to(self, data: bytes, peer: Any) -> None:
        w = self._writers.get(peer) or self._writers.get("link")
        if w is None:
            raise LinkClosedError(f"tcp peer {peer} is not connected")
        w.write(data)

    def admit(self, peer: Any) -> None:
        self._admitted.add(peer)

    def forget(self, peer: Any) -> None:
        if peer != "link":
            self._admitted.discard(peer)

    def broadcast(self, data: bytes) -> None:
        # tcpin: only clients that an admitted vehicle spoke from; tcpout: the one connection
        for peer, w in list(self._writers.items()):
            if peer in self._admitted:
                w.write(data)

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._server is not None and self._server.sockets:
            return self._server.sockets[0].getsockname()[:2]
        return None

    async def close(self) -> None:
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            try:
                await t
            except asyncio.CancelledError:
                pass
        for w in list(self._writers.values()):
            w.close()
        self._writers.clear()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None


class SerialTransport(Transport):
    """A serial port (or a pty) in raw 8N1 mode, read through the event loop's reader."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._fd: int | None = None

    async def open(self, on_data: OnData) -> None:
        import termios
        import tty

        try:
            fd = os.open(self.endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            raise ConnectionUrlError(
                f"--connect: cannot open {self.endpoint.device}: {err.strerror};"
                " check the device path and permissions (group dialout)"
            ) from None
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.endpoint.baud}", None)
            if speed is None:
                raise ConnectionUrlError(
                    f"--connect: baud {self.endpoint.baud} is not supported; use e.g. 57600 or 115200"
                )
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as err:
            log.debug("%s: not a tty (%s); using it as a plain stream", self.endpoint.device, err)
        self._fd = fd

        def readable() -> None:
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                return
            except OSError as err:
                log.warning("serial read failed: %s", err)
                return
            if data:
                on_data(data, "link")

        asyncio.get_running_loop().add_reader(fd, readable)

    def send_to(self, data: bytes, peer: Any) -> None:
        if self._fd is None:
            raise LinkClosedError("the serial link is closed")
        try:
            os.write(self._fd, data)
        except BlockingIOError:
            log.warning("serial port busy: dropped %d bytes", len(data))

    def broadcast(self, data: bytes) -> None:
        self.send_to(data, "link")

    async def close(self) -> None:
        if self._fd is not None:
            asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None


def open_transport(endpoint: Endpoint) -> Transport:
    if endpoint.kind in (LinkKind.UDP_IN, LinkKind.UDP_OUT):
        return UdpTransport(endpoint)
    if endpoint.kind in (LinkKind.TCP_IN, LinkKind.TCP_OUT):
        return TcpTransport(endpoint)
    return SerialTransport(endpoint)
