"""Connection strings: one parser for ``markercli sim`` and ``markercli fly``, and opening a
pymavlink connection that speaks MAVLink 2 without touching the process environment.

Accepted forms (:data:`ACCEPTED_FORMS`)::

    udpin:HOST:PORT      listen for the vehicle (udp:HOST:PORT means the same)
    udpout:HOST:PORT     send to a vehicle / ground station listening there
    tcp:HOST:PORT        connect to a TCP server (SITL's default serial0 is tcp:127.0.0.1:5760)
    tcpin:HOST:PORT      accept one TCP client
    /dev/ttyUSB0[,BAUD]  a serial port (telemetry radio, USB autopilot); BAUD default 57600
    serial:DEVICE[:BAUD] the same, spelled out (serial:/dev/ttyACM0:115200, serial:COM3,57600)
"""

from __future__ import annotations

import contextlib
import io

import errno
import os
import socket
from dataclasses import dataclass

from markercli.errors import InputError, LinkError
from markercli.mavlink.protocol import mavlink

DEFAULT_BAUD = 57600
ACCEPTED_FORMS = ("udpin:HOST:PORT", "udp:HOST:PORT (= udpin)", "udpout:HOST:PORT", "tcp:HOST:PORT",
                  "tcpin:HOST:PORT", "/dev/ttyUSB0[,BAUD]", "serial:DEVICE[:BAUD]")
_NET_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string. kind: udpin | udpout | tcp | tcpin | serial.

    host/port for the network kinds, device/baud for serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def pymavlink_device(self) -> str:
        """The string pymavlink's mavlink_connection takes for it."""
        if self.kind == "serial":
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"serial:{self.device}:{self.baud}" if self.kind == "serial" else self.pymavlink_device


def _unknown(connection: str, why: str = "") -> InputError:
    return InputError(f"connection {connection!r}{': ' + why if why else ''}: expected one of "
                      + ", ".join(ACCEPTED_FORMS))


def _baud(connection: str, text: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise InputError(f"connection {connection!r}: baud rate {text!r} is not a whole number") from None
    if not 50 <= baud <= 20_000_000:
        raise InputError(f"connection {connection!r}: baud rate {baud} is out of range (50 to 20000000)")
    return baud


def _parse_serial(connection: str, rest: str, baud: int | None) -> ConnectionSpec:
    device, sep_baud = rest, None
    for sep in (",", ":"):
        head, s, tail = rest.rpartition(sep)
        if s and head and tail.isdigit():
            device, sep_baud = head, tail
            break
    if sep_baud is None and "," in rest:
        device, _, bad = rest.rpartition(",")
        _baud(connection, bad)   # raises: not a whole number
    if not device:
        raise _unknown(connection, "no serial device named")
    b = _baud(connection, sep_baud) if sep_baud is not None else (baud or DEFAULT_BAUD)
    return ConnectionSpec("serial", device=device, baud=b)


def parse_connection(connection: str, baud: int | None = None) -> ConnectionSpec:
    """Parse any accepted form (InputError naming the accepted forms otherwise).

    baud: the rate for a serial device that does not name one (default 57600)."""
    text = connection.strip()
    if not text:
        raise _unknown(connection, "empty")
    if text.startswith("serial:"):
        return _parse_serial(connection, text[len("serial:"):], baud)
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        return _parse_serial(connection, text, baud)
    kind, sep, rest = text.partition(":")
    if not sep or kind not in _NET_KINDS:
        raise _unknown(connection)
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise _unknown(connection, "expected HOST:PORT after the kind")
    try:
        port = int(port_s)
    except ValueError:
        raise _unknown(connection, f"port {port_s!r} is not a number") from None
    kind = _NET_KINDS[kind]
    listening = kind in ("udpin", "tcpin")
    if not (0 if listening else 1) <= port < 65536:
        raise InputError(f"connection {connection!r}: port must be 1 to 65535"
                         + (" (0: one the system picks)" if listening else ""))
    return ConnectionSpec(kind, host=host, port=port)


def parse_udp_connection(connection: str) -> ConnectionSpec:
    """udpin / udpout only (the simulator's endpoint)."""
    spec = parse_connection(connection)
    if spec.kind not in ("udpin", "udpout"):
        raise InputError(f"connection {connection!r}: the simulator speaks UDP only: "
                         "udpout:HOST:PORT or udpin:HOST:PORT")
    return spec


def resolve_ipv4(spec: ConnectionSpec, connection: str) -> str:
    try:
        return socket.getaddrinfo(spec.host, spec.port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError):
        raise InputError(f"connection {connection!r}: {spec.host!r} is not an IPv4 address or a known "
                         "host name") from None


def bind_error(exc: OSError, connection: str, host: str, port: int) -> Exception:
    """The project error for a failed bind (port taken, address not ours, other)."""
    if exc.errno == errno.EADDRINUSE:
        return InputError(f"{connection}: UDP port {port} is already in use on {host} (another simulator "
                          "or ground station?)")
    if exc.errno == errno.EADDRNOTAVAIL:
        return InputError(f"{connection}: {host} is not an address of this machine")
    return LinkError(f"{connection}: cannot open the UDP socket ({exc.strerror})")


def check_udp_port_free(spec: ConnectionSpec, connection: str) -> None:
    """InputError if another socket listens on the udpin port.

    pymavlink binds with SO_REUSEADDR, which on Linux lets a second listener share the port
    silently (each then gets some of the datagrams): probe with a plain bind first."""
    host = resolve_ipv4(spec, connection)
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, spec.port))
    except OSError as exc:
        raise bind_error(exc, connection, host, spec.port) from None
    finally:
        probe.close()


def use_mavlink2(conn, source_system: int, source_component: int) -> None:
    """Make a pymavlink connection encode and decode MAVLink 2 with the ardupilotmega dialect,
    whatever the process environment says (no MAVLINK20 variable needed)."""
    conn.mav = mavlink.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False   # no auto-switch: it would call mavutil.set_dialect and set MAVLINK20


def open_connection(connection: str, *, baud: int | None = None, source_system: int = 255,
                    source_component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER):
    """A pymavlink connection for any accepted form, speaking MAVLink 2.

    InputError: a string that does not parse, a host name that does not resolve, a serial device
    that does not exist, a UDP port another listener holds. LinkError: anything else the OS refuses."""
    from pymavlink import mavutil

    spec = parse_connection(connection, baud)
    if spec.kind == "serial" and not os.path.exists(spec.device) and not spec.device.upper().startswith("COM"):
        raise InputError(f"connection {connection!r}: no serial device {spec.device}")
    if spec.kind != "serial":
        resolve_ipv4(spec, connection)  # an unknown host is refused as the simulator refuses it, in one line
    if spec.kind == "udpin" and spec.port != 0:
        check_udp_port_free(spec, connection)
    try:
        # pymavlink prints its TCP retries ("[Errno 111] Connection refused sleeping") on stdout,
        # which is the results stream: the refusal below is the one line the user gets
        with contextlib.redirect_stdout(io.StringIO()):
            conn = mavutil.mavlink_connection(spec.pymavlink_device, baud=spec.baud, source_system=source_system,
                                              source_component=source_component, autoreconnect=True)
    except Exception as exc:  # pymavlink raises bare OSError / serial errors / ValueError
        raise InputError(f"cannot open MAVLink connection '{connection}': {exc}") from exc
    use_mavlink2(conn, source_system, source_component)
    return conn
