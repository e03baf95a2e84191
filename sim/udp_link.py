"""The simulator's UDP socket (udpout / udpin) with seeded packet loss both ways."""

from __future__ import annotations

import socket

import numpy as np

from markercli.errors import InputError
from markercli.mavlink.connections import bind_error, parse_udp_connection, resolve_ipv4


def parse_connection(connection: str) -> tuple[str, str, int]:
    """("udpout" | "udpin", host, port) from 'udpout:127.0.0.1:14550' (udp: means udpin);
    the one parser of markercli.mavlink.connections."""
    spec = parse_udp_connection(connection)
    return spec.kind, spec.host, spec.port


class UdpLink:
    """A non-blocking UDP socket with seeded packet loss both ways."""

    def __init__(self, connection: str, packet_loss: float = 0.0, seed: int = 0):
        if not 0.0 <= packet_loss < 1.0:
            raise InputError(f"packet loss must be in [0, 1), got {packet_loss}")
        spec = parse_udp_connection(connection)
        self.kind, port = spec.kind, spec.port
        self.loss = packet_loss
        self.rng = np.random.default_rng([seed, 0x1055])
        host = resolve_ipv4(spec, connection)
        # no SO_REUSEADDR: on Linux it would let two listeners share a UDP port without an error
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.kind == "udpin":
                self.sock.bind((host, port))
                self.peer = None
            else:
                loopback = host.startswith("127.")
                self.sock.bind(("127.0.0.1" if loopback else "", 0))
                self.peer = (host, port)
        except OSError as exc:
            self.sock.close()
            raise bind_error(exc, connection, host, port) from None
        self.sock.setblocking(False)
        self.sent = self.dropped_out = self.received = self.dropped_in = 0

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        if self.loss and self.rng.random() < self.loss:
            self.dropped_out += 1
            return
        try:
            self.sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:  # nobody listening (ECONNREFUSED) or buffer full: like a lossy radio
            pass

    def receive(self) -> list[bytes]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ECONNREFUSED from an earlier send: ignore
                continue
            if self.loss and self.rng.random() < self.loss:
                self.dropped_in += 1
                continue
            self.received += 1
            if self.kind == "udpin":
                self.peer = addr
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


class _Writer:
    def __init__(self, link: UdpLink):
        self.link = link

    def write(self, data: bytes) -> None:
        self.link.send(bytes(data))
