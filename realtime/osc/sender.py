"""OscFeed: sends each output frame as OSC bundle(s) to several UDP targets, never blocking.

The engine calls `process(frame)` once per frame from its real-time loop, so sending must never
wait and never raise because of the network. Each target gets its own non-blocking *connected*
UDP socket: connecting is what lets Linux report an ICMP "port unreachable" from a peer that is
not listening (as ConnectionRefusedError on a later send), which we count per target instead of
silently losing every frame. A full socket buffer (BlockingIOError) drops that packet, counted.
"""
from __future__ import annotations

import socket
import time
from dataclasses import dataclass

from realtime.osc.codec import ntp_timetag
from realtime.osc.schema import DEFAULT_PREFIX, FeedFrame, FeedSchema, make_schema


def parse_target(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or '[v6]:PORT') → (host, port), with a ValueError a user can act on."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text:
        raise ValueError(f"OSC target {text!r} must be HOST:PORT, e.g. 127.0.0.1:9000")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"OSC target {text!r}: write IPv6 addresses in brackets, e.g. [::1]:9000")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ValueError(f"OSC target {text!r}: port must be a number 1..65535")
    return host, int(port_text)


@dataclass
class TargetStats:
    """Per-target counters; errors never propagate to the engine."""

    address: tuple[str, int]
    packets: int = 0          # datagrams handed to the kernel
    bytes: int = 0
    refused: int = 0          # ICMP port unreachable reported (nobody listening there)
    dropped: int = 0          # socket buffer full: packet not sent
    errors: int = 0           # every failed send (refused + dropped + other OSErrors)
    last_error: str = ""
    last_refused: int = -1    # send attempt (counted from 0) that the latest refusal ended

    @property
    def refusing(self) -> bool:
        """Nobody listening there as of the latest sends. A connected UDP socket reports the ICMP
        refusal of one datagram on the next send, so while the port is closed every other send
        fails: a refusal within the last two attempts means the port is still closed."""
        return self.refused > 0 and self.packets + self.errors - 1 - self.last_refused <= 2

    def summary_line(self) -> str:
        """One plain line for the end-of-show summary."""
        where = f"OSC {self.address[0]}:{self.address[1]}"
        if self.refusing:
            return f"{where}: no one is listening there (start the receiver, or --osc none)"
        line = f"{where}: {self.packets} packets sent"
        if self.refused:
            line += f"; no one listened for a while ({self.refused} refused)"
        if self.dropped:
            line += f"; {self.dropped} dropped (socket buffer full)"
        other = self.errors - self.refused - self.dropped
        if other:
            line += f"; {other} failed ({self.last_error})"
        return line


@dataclass
class _Target:
    sock: socket.socket
    stats: TargetStats


class OscFeed:
    """The per-frame OSC output. `process(frame)` encodes once and sends to every target."""

    def __init__(self, targets: list[str | tuple[str, int]], schema: FeedSchema | str = "flat",
                 prefix: str = DEFAULT_PREFIX, orientations: bool = False) -> None:
        if not targets:
            raise ValueError("OscFeed needs at least one target HOST:PORT")
        self.schema = make_schema(schema, prefix, orientations) if isinstance(schema, str) else schema
        self._targets = [self._open(target) for target in targets]
        self.frames = 0

    @staticmethod
    def _open(target: str | tuple[str, int]) -> _Target:
        host, port = parse_target(target) if isinstance(target, str) else target
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as error:
            raise ValueError(f"OSC target {host}:{port}: cannot resolve host ({error.strerror})") from None
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setblocking(False)
        if family == socket.AF_INET:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)  # allow x.x.x.255 targets
        try:
            sock.connect(sockaddr)
        except OSError as error:
            sock.close()
            raise ValueError(f"OSC target {host}:{port}: {error.strerror or error}") from None
        return _Target(sock, TargetStats((host, port)))

    @property
    def stats(self) -> list[TargetStats]:
        return [target.stats for target in self._targets]

    def process(self, frame: FeedFrame, unix_time: float | None = None) -> int:
        """Send one frame; returns the number of datagrams sent successfully (all targets).

        The bundle timetag is `unix_time` (when the frame is meant to be shown; default now).
        """
        timetag = ntp_timetag(time.time() if unix_time is None else unix_time)
        packets = self.schema.encode(frame, timetag)
        self.frames += 1
        return sum(self._send(target, packet) for target in self._targets for packet in packets)

    @staticmethod
    def _send(target: _Target, packet: bytes) -> bool:
        stats = target.stats
        try:
            target.sock.send(packet)
        except ConnectionRefusedError as error:  # the ICMP error of an earlier datagram
            stats.last_refused = stats.packets + stats.errors
            stats.refused += 1
            stats.errors += 1
            stats.last_error = str(error)
            return False
        except BlockingIOError as error:
            stats.dropped += 1
            stats.errors += 1
            stats.last_error = str(error)
            return False
        except OSError as error:  # network down, no route, message too long ...
            stats.errors += 1
            stats.last_error = str(error)
            return False
        stats.packets += 1
        stats.bytes += len(packet)
        return True

    def reset(self) -> None:
        """Zero the counters (targets and sockets kept)."""
        self.frames = 0
        for target in self._targets:
            target.stats = TargetStats(target.stats.address)

    def close(self) -> None:
        for target in self._targets:
            target.sock.close()

    def __enter__(self) -> OscFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
