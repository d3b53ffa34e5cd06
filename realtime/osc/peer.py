"""A receiving OSC peer on the loopback, for checks of what the feed really put on the wire.

Tests read the messages the show sent; benchmarks read when each packet arrived. The socket is
read on a thread of its own so the packets are stamped as they come in, not when someone asks.
"""
from __future__ import annotations

import socket
import threading
import time

from realtime.osc.codec import OscMessage, decode_packet


class RecordingPeer:
    """Binds a free UDP port on 127.0.0.1 and keeps every packet: (time.monotonic() on arrival, messages)."""

    def __init__(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.2)  # how often the thread looks whether close() was called
        self.port: int = self._sock.getsockname()[1]
        self.packets: list[tuple[float, list[OscMessage]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            self.packets.append((time.monotonic(), decode_packet(data)))

    def messages(self) -> list[OscMessage]:
        """Every message received so far, in arrival order."""
        return [message for _, messages in self.packets for message in messages]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close()
