"""Share one vehicle's MAVLink link between `fly` and ground stations (routing as mavlink-router does).

Three kinds of endpoint: the vehicle, the mission's link and any number of
ground stations. Each endpoint's system and component ids are learnt from the
packets it sends. A packet goes to every other endpoint, except

- one the packet's own (sysid, compid) came from (no echo, no loops);
- when it names a target: ``target_system`` 0 (or none) is a broadcast;
  otherwise it goes only to endpoints that sent from that system (and, if
  ``target_component`` is not 0, from that component).

So QGroundControl, Mission Planner or MAVProxy can watch a flight on a map,
see the uploaded mission, and take over: a mode change from a ground station
reaches the vehicle, and the mission sees it in HEARTBEAT as a pilot taking
over (it stops commanding). The vehicle's answers to one station (COMMAND_ACK,
MISSION_REQUEST, PARAM_VALUE to its ids) reach that station only.

A packet seen again within :data:`DEDUP_WINDOW_S` (the same sysid, compid,
seq, msgid and bytes: the same packet over a second path) is dropped.

Packets are relayed whole, not re-encoded (one per datagram): pymavlink frames
them and checks their CRC; packets of a message the dialect does not know are
relayed as broadcasts.

Ground-station endpoints: ``udpout:HOST:PORT`` sends to a station listening
there (QGroundControl listens on 14550), ``udpin:HOST:PORT`` waits for a
station to send first and answers to its address.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from markercli.errors import InputError

_MAX_DATAGRAM = 65535
#: how long a packet is remembered to drop its duplicates (a second path delivers within
#: milliseconds; a source's seq wraps after 256 packets, seconds at telemetry rates)
DEDUP_WINDOW_S = 0.25


@dataclass(frozen=True)
class Packet:
    """One MAVLink packet as it came (`buf`) and the ids routing reads from it. target_system /
    target_component: None when the message has no such field (or the dialect does not know it)."""

    buf: bytes
    sysid: int
    compid: int
    seq: int
    msgid: int
    target_system: int | None = None
    target_component: int | None = None


def packet_of(msg) -> Packet | None:
    """The Packet of a message pymavlink parsed (None for BAD_DATA: a bad CRC or a torn packet)."""
    if msg.get_type() == "BAD_DATA":
        return None
    buf = bytes(msg.get_msgbuf())
    if len(buf) < 8:
        return None
    if buf[0] == 0xFD:  # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, msgid (3 bytes)
        seq, sysid, compid, msgid = buf[4], buf[5], buf[6], int.from_bytes(buf[7:10], "little")
    else:  # MAVLink 1: magic, len, seq, sys, comp, msgid
        seq, sysid, compid, msgid = buf[2], buf[3], buf[4], buf[5]
    return Packet(buf, sysid, compid, seq, msgid, getattr(msg, "target_system", None),
                  getattr(msg, "target_component", None))


class Routes:
    """The (sysid, compid) pairs one endpoint has sent from, and whether a packet goes to it."""

    def __init__(self) -> None:
        self.pairs: set[tuple[int, int]] = set()
        self.systems: set[int] = set()

    def learn(self, p: Packet) -> None:
        self.pairs.add((p.sysid, p.compid))
        self.systems.add(p.sysid)

    def accepts(self, p: Packet) -> bool:
        if (p.sysid, p.compid) in self.pairs:
            return False  # it came from there
        if not p.target_system:
            return True  # no target, or 0: a broadcast
        if p.target_component:
            return (p.target_system, p.target_component) in self.pairs
        return p.target_system in self.systems


class Dedup:
    """Remembers packets for `window_s` seconds (clock: seconds) to drop their duplicates."""

    def __init__(self, window_s: float = DEDUP_WINDOW_S, clock=time.monotonic):
        self.window_s = window_s
        self._clock = clock
        self._order: deque[tuple[float, tuple]] = deque()
        self._keys: set[tuple] = set()
        self.dropped = 0

    def seen(self, p: Packet) -> bool:
        """True (and counted) if the same packet came within the window; else remember it."""
        now = self._clock()
        while self._order and self._order[0][0] < now - self.window_s:
            self._keys.discard(self._order.popleft()[1])
        key = (p.sysid, p.compid, p.seq, p.msgid, hash(p.buf))
        if key in self._keys:
            self.dropped += 1
            return True
        self._keys.add(key)
        self._order.append((now, key))
        return False


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"{what} '{text}': expected HOST:PORT, e.g. 127.0.0.1:14550")
    try:
        return socket.gethostbyname(host), int(port)
    except OSError as exc:
        raise InputError(f"{what} '{text}': host {host!r} does not resolve ({exc})") from None


def _parser():
    """A pymavlink parser (MAVLink 1 and 2, ardupilotmega dialect) that frames packets and checks CRCs."""
    from markercli.mavlink.protocol import mavlink

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


@dataclass
class _UdpEnd:
    """One UDP endpoint: a socket and the address datagrams go to (None until a peer has sent)."""

    sock: socket.socket
    peer: tuple[str, int] | None
    name: str
    fixed_peer: bool = False
    sent: int = field(default=0)
    routes: Routes = field(default_factory=Routes)
    parser: object = field(default_factory=lambda: _parser())

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:  # a ground station that went away (ICMP port unreachable): keep routing
            pass

    def receive(self) -> list[bytes]:
        got = []
        while True:
            try:
                data, addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return got
            except OSError:  # ECONNREFUSED from an earlier send, on Linux
                continue
            if not self.fixed_peer:
                self.peer = addr
            got.append(data)


def _packets(end: _UdpEnd) -> list[Packet]:
    """The MAVLink packets that have come to `end` (bad CRCs and torn packets dropped)."""
    out = []
    for data in end.receive():
        try:
            msgs = end.parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises on some garbage even when robust
            continue
        out += [p for p in map(packet_of, msgs) if p is not None]
    return out


def open_udp_end(connection: str, what: str) -> _UdpEnd:
    """A UDP endpoint from ``udpout:HOST:PORT`` (send there) or ``udpin:HOST:PORT`` (bind, answer the sender)."""
    kind, sep, rest = connection.partition(":")
    if not sep or kind not in ("udpout", "udpin", "udp"):
        raise InputError(f"{what} '{connection}': expected udpout:HOST:PORT (a ground station listening there) "
                         "or udpin:HOST:PORT (wait for one to send)")
    addr = _host_port(rest, what)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    if kind == "udpout":
        sock.bind(("0.0.0.0" if addr[0] != "127.0.0.1" else "127.0.0.1", 0))
        return _UdpEnd(sock, addr, connection, fixed_peer=True)
    try:
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise InputError(f"{what} '{connection}': cannot listen there ({exc.strerror})") from None
    return _UdpEnd(sock, None, connection)


class MavlinkRouter:
    """Relays between a vehicle, the mission's link and ground stations, in a thread.

    vehicle: the vehicle's connection string, as `fly --sitl` takes it (``udpin:``/``udp:`` to
    listen, ``udpout:`` to send first, ``tcp:``, a serial device). gcs: ground-station endpoints.
    The mission connects to :attr:`client_connection`."""

    def __init__(self, vehicle: str, gcs: list[str], *, baud: int | None = None):
        self._gcs = [open_udp_end(g, "--gcs") for g in gcs]
        self._client = _UdpEnd(self._bound_loopback(), None, "mission")
        self._vehicle_udp: _UdpEnd | None = None
        self._vehicle_stream = None
        from markercli.mavlink.connections import open_connection, parse_connection

        spec = parse_connection(vehicle, baud)  # one line naming the accepted forms if it does not parse
        if spec.kind in ("udpin", "udpout"):
            self._vehicle_udp = open_udp_end(f"{spec.kind}:{spec.host}:{spec.port}", "--sitl")
        else:
            self._vehicle_stream = open_connection(vehicle, baud=baud)
        self._vehicle_routes = self._vehicle_udp.routes if self._vehicle_udp is not None else Routes()
        self.dedup = Dedup()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-router", daemon=True)
        self.error: BaseException | None = None

    @staticmethod
    def _bound_loopback() -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        return sock

    @property
    def client_connection(self) -> str:
        """The pymavlink connection string the mission's link uses (``udpout:127.0.0.1:PORT``)."""
        return f"udpout:127.0.0.1:{self._client.sock.getsockname()[1]}"

    @property
    def vehicle_port(self) -> int | None:
        """The local UDP port the vehicle side is bound to (for ``udpin:...:0``), else None."""
        return self._vehicle_udp.sock.getsockname()[1] if self._vehicle_udp is not None else None

    def start(self) -> MavlinkRouter:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for end in (*self._gcs, self._client, *([self._vehicle_udp] if self._vehicle_udp else [])):
            end.sock.close()
        if self._vehicle_stream is not None:
            self._vehicle_stream.close()

    def __enter__(self) -> MavlinkRouter:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the relay ---------------------------------------------------------

    def _from_vehicle(self) -> list[Packet]:
        if self._vehicle_udp is not None:
            return _packets(self._vehicle_udp)
        got = []
        while (msg := self._vehicle_stream.recv_msg()) is not None:
            if (p := packet_of(msg)) is not None:
                got.append(p)
        return got

    def _to_vehicle(self, data: bytes) -> None:
        if self._vehicle_udp is not None:
            self._vehicle_udp.send(data)
        else:
            self._vehicle_stream.write(data)

    def _wait(self) -> None:
        socks = [e.sock for e in (self._client, *self._gcs)]
        if self._vehicle_udp is not None:
            socks.append(self._vehicle_udp.sock)
        else:
            fd = getattr(self._vehicle_stream, "fd", None)
            if fd is not None:
                socks.append(fd)
        select.select(socks, [], [], 0.005)

    def _route(self, src_routes: Routes, packets: list[Packet]) -> None:
        """Send each new packet from the endpoint with `src_routes` to every endpoint that accepts it."""
        ends = [(self._vehicle_routes, self._to_vehicle), (self._client.routes, self._client.send),
                *((g.routes, g.send) for g in self._gcs)]
        for p in packets:
            if self.dedup.seen(p):
                continue
            src_routes.learn(p)
            for routes, send in ends:
                if routes is not src_routes and routes.accepts(p):
                    send(p.buf)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._wait()
                self._route(self._vehicle_routes, self._from_vehicle())
                for end in (self._client, *self._gcs):
                    self._route(end.routes, _packets(end))
        except BaseException as exc:  # reported by the owner; a dead router looks like a lost link
            self.error = exc
