"""Connection strings (one parser for sim and fly), serial links over a pseudo-terminal pair,
a UDP port another listener holds, and MAVLink 2 without the MAVLINK20 environment variable."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

from markercli.errors import InputError
from markercli.mavlink import protocol as proto
from markercli.mavlink.connections import ACCEPTED_FORMS, parse_connection, parse_udp_connection
from markercli.mavlink.protocol import CopterMode, mavlink
from markercli.mavlink_link import VehicleLink


@pytest.mark.parametrize("text, kind, device, baud, host, port", [
    ("/dev/ttyUSB0", "serial", "/dev/ttyUSB0", 57600, "", 0),
    ("/dev/ttyACM0,115200", "serial", "/dev/ttyACM0", 115200, "", 0),
    ("serial:/dev/ttyACM0:921600", "serial", "/dev/ttyACM0", 921600, "", 0),
    ("serial:COM3,57600", "serial", "COM3", 57600, "", 0),
    ("udpin:0.0.0.0:14550", "udpin", "", 57600, "0.0.0.0", 14550),
    ("udp:127.0.0.1:14550", "udpin", "", 57600, "127.0.0.1", 14550),
    ("udpout:127.0.0.1:14551", "udpout", "", 57600, "127.0.0.1", 14551),
    ("tcp:127.0.0.1:5760", "tcp", "", 57600, "127.0.0.1", 5760),
])
def test_accepted_forms(text, kind, device, baud, host, port):
    spec = parse_connection(text)
    assert (spec.kind, spec.device, spec.baud, spec.host, spec.port) == (kind, device, baud, host, port)


def test_baud_option_applies_to_a_device_that_names_none():
    assert parse_connection("/dev/ttyUSB0", baud=921600).baud == 921600
    assert parse_connection("/dev/ttyUSB0,57600", baud=921600).baud == 57600


@pytest.mark.parametrize("text", ["bogus", "udpin:14550", "foo:1.2.3.4:5", "", "udpout:127.0.0.1:0",
                                  "udpin:127.0.0.1:99999", "/dev/ttyUSB0,fast"])
def test_unknown_or_bad_strings_name_the_accepted_forms(text):
    with pytest.raises(InputError) as e:
        parse_connection(text)
    msg = str(e.value)
    assert "\n" not in msg
    if "baud" not in msg and "port must" not in msg:
        assert all(form in msg for form in ACCEPTED_FORMS)


def test_the_simulator_takes_udp_only():
    assert parse_udp_connection("udpout:127.0.0.1:14550").kind == "udpout"
    with pytest.raises(InputError, match="UDP only"):
        parse_udp_connection("tcp:127.0.0.1:5760")


def test_a_udp_port_another_listener_holds_is_refused():
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as pymavlink's own listener does
    other.bind(("127.0.0.1", 0))
    port = other.getsockname()[1]
    try:
        with pytest.raises(InputError, match=f"UDP port {port} is already in use"):
            VehicleLink(f"udpin:127.0.0.1:{port}")
    finally:
        other.close()


def test_missing_serial_device_is_bad_input():
    with pytest.raises(InputError, match="no serial device"):
        VehicleLink("/dev/ttyDOESNOTEXIST0,57600")


def test_mavlink2_without_the_environment_variable(monkeypatch):
    """LANDING_TARGET's position fields are MAVLink 2 extensions: they survive the link."""
    monkeypatch.delenv("MAVLINK20", raising=False)
    link = VehicleLink("udpin:127.0.0.1:0")
    try:
        assert link.conn.WIRE_PROTOCOL_VERSION == "2.0" and "MAVLINK20" not in os.environ
        port = link.conn.port.getsockname()[1]
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        link.conn.mav.set_send_callback(lambda m, *a: None)
        packer = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        got = []
        rx = mavlink.MAVLink(None)
        recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        recv.bind(("127.0.0.1", 0))
        recv.settimeout(2.0)
        # the link answers whoever spoke last: speak from `recv`'s port, then read its LANDING_TARGET
        recv.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(packer), ("127.0.0.1", port))
        deadline = time.monotonic() + 2.0
        while not link.conn.last_address and time.monotonic() < deadline:
            link.poll()
            time.sleep(0.01)
        link.landing_target(0.1, -0.2, 5.0, (1.0, 0.5, 5.0))
        data = recv.recv(300)
        got = rx.parse_buffer(data)
        assert got and got[0].get_type() == "LANDING_TARGET" and got[0].position_valid == 1
        assert got[0].x == pytest.approx(1.0) and got[0].frame == mavlink.MAV_FRAME_BODY_FRD
        out.close()
        recv.close()
    finally:
        link.close()


def _vehicle_over_pty(master: int, stop: threading.Event, seen: list) -> None:
    """A tiny ArduCopter stand-in on the pty's master side: 5 Hz HEARTBEAT (GUIDED), and it
    records what the ground station sends."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    os.set_blocking(master, False)
    while not stop.is_set():
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(CopterMode.GUIDED),
                                               mavlink.MAV_STATE_STANDBY, 3)
        os.write(master, hb.pack(mav))
        try:
            data = os.read(master, 4096)
            seen.extend(m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        except BlockingIOError:
            pass
        time.sleep(0.2)


@pytest.mark.parametrize("form", ["{dev},115200", "serial:{dev}:57600"])
def test_serial_link_over_a_pseudo_terminal(form):
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)   # a serial port carries bytes: no echo, no line editing (pyserial does the same)
    dev = os.ttyname(slave)
    stop, seen = threading.Event(), []
    t = threading.Thread(target=_vehicle_over_pty, args=(master, stop, seen), daemon=True)
    t.start()
    link = VehicleLink(form.format(dev=dev))
    try:
        link.connect(timeout_s=10)
        assert link.target_system == 1 and link.mode == "GUIDED"
        link._send(proto.mission_start())
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not any(m.get_type() == "COMMAND_LONG" for m in seen):
            link.poll()
            time.sleep(0.05)
        cmds = [m for m in seen if m.get_type() == "COMMAND_LONG"]
        assert cmds and cmds[0].command == mavlink.MAV_CMD_MISSION_START
        assert cmds[0].param1 == 0 and cmds[0].param2 == 0
        assert any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER for m in seen)  # fly is an onboard computer
    finally:
        stop.set()
        t.join(2)
        link.close()
        os.close(master)
        os.close(slave)


def test_a_refused_tcp_connection_is_one_line_and_prints_nothing_on_stdout(capsys):
    """pymavlink prints its TCP retries on stdout; the results stream stays clean (issue 15)."""
    import pytest

    from markercli.errors import InputError
    from markercli.mavlink.connections import open_connection

    with pytest.raises(InputError) as exc:
        open_connection("tcp:127.0.0.1:1")
    assert "Connection refused" in str(exc.value) and "\n" not in str(exc.value)
    assert capsys.readouterr().out == ""
