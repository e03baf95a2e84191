"""Share one vehicle's MAVLink link between `fly` and ground stations (like mavlink-router).

Everything the vehicle sends goes to the mission's link and to every ground
station; whatever the mission or a ground station sends goes to the vehicle.
So QGroundControl, Mission Planner or MAVProxy can watch a flight on a map,
see the uploaded mission, and take over: a mode change from a ground station
reaches the vehicle, and the mission sees it in HEARTBEAT as a pilot taking
over (it stops commanding).

Packets are relayed whole, not re-encoded: over UDP each datagram as it came;
from a stream (TCP, serial) each MAVLink packet as pymavlink framed it.

Ground-station endpoints: ``udpout:HOST:PORT`` sends to a station listening
there (QGroundControl listens on 14550), ``udpin:HOST:PORT`` waits for a
station to send first and answers to its address.
"""

from __future__ import annotations

import select
import socket
import threading
from dataclasses import dataclass, field

from markercli.errors import InputError

_MAX_DATAGRAM = 65535


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"{what} '{text}': expected HOST:PORT, e.g. 127.0.0.1:14550")
    try:
        return socket.gethostbyname(host), int(port)
    except OSError as exc:
        raise InputError(f"{what} '{text}': host {host!r} does not resolve ({exc})") from None


@dataclass
class _UdpEnd:
    """One UDP endpoint: a socket and the address datagrams go to (None until a peer has sent)."""

    sock: socket.socket
    peer: tuple[str, int] | None
    name: str
    fixed_peer: bool = False
    sent: int = field(default=0)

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

    def _from_vehicle(self) -> list[bytes]:
        if self._vehicle_udp is not None:
            return self._vehicle_udp.receive()
        got = []
        while (msg := self._vehicle_stream.recv_msg()) is not None:
            if msg.get_type() != "BAD_DATA":
                got.append(msg.get_msgbuf())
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

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._wait()
                for data in self._from_vehicle():
                    self._client.send(data)
                    for g in self._gcs:
                        g.send(data)
                for end in (self._client, *self._gcs):
                    for data in end.receive():
                        self._to_vehicle(data)
        except BaseException as exc:  # reported by the owner; a dead router looks like a lost link
            self.error = exc
