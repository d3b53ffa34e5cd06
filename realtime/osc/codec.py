"""Minimal OSC 1.0 wire format: encode messages and timetagged bundles, decode strictly.

Why our own and not python-osc's builders: the feed sends ~25-60 bundles a second from the engine
thread, and the builders append argument by argument in Python (hundreds of µs for a 63-float
pose). Here a message is a precomputed address+type-tag header plus one numpy big-endian cast of
its floats. The decoder is strict (every length, padding and type tag checked) because it faces
whatever arrives on the control port.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

BUNDLE_TAG = b"#bundle\x00"
NTP_UNIX_OFFSET = 2_208_988_800  # seconds from 1900-01-01 (NTP epoch) to 1970-01-01 (Unix epoch)
IMMEDIATELY = 1  # the OSC timetag meaning "process on arrival"
_BIG_ENDIAN_F32 = np.dtype(">f4")


class OscDecodeError(ValueError):
    """A datagram that is not well-formed OSC."""


def osc_string(text: str | bytes) -> bytes:
    """An OSC-string: the bytes, a NUL, padded with NULs to a multiple of 4."""
    raw = text.encode("utf-8") if isinstance(text, str) else text
    if b"\x00" in raw:
        raise ValueError(f"OSC strings cannot contain NUL: {raw!r}")
    return raw + b"\x00" * (4 - len(raw) % 4)


def ntp_timetag(unix_seconds: float) -> int:
    """64-bit NTP fixed point (32.32) for a Unix time, as used in OSC bundle headers."""
    seconds = int(unix_seconds // 1)
    fraction = int((unix_seconds - seconds) * (1 << 32)) & 0xFFFFFFFF
    return ((seconds + NTP_UNIX_OFFSET) << 32) | fraction


def unix_time(timetag: int) -> float:
    """Inverse of `ntp_timetag` (to ~0.23 ns)."""
    return (timetag >> 32) - NTP_UNIX_OFFSET + (timetag & 0xFFFFFFFF) / (1 << 32)


def encode_message(address: str, type_tags: str, args: tuple | list = ()) -> bytes:
    """General (slow-path) message encoder for the types i f s T F N; used for rare messages."""
    if not address.startswith("/"):
        raise ValueError(f"OSC address must start with '/': {address!r}")
    parts = [osc_string(address), osc_string("," + type_tags)]
    values = iter(args)
    for tag in type_tags:
        if tag == "i":
            parts.append(struct.pack(">i", int(next(values))))
        elif tag == "f":
            parts.append(struct.pack(">f", float(next(values))))
        elif tag == "s":
            parts.append(osc_string(str(next(values))))
        elif tag not in "TFN":
            raise ValueError(f"unsupported OSC type tag {tag!r}")
    return b"".join(parts)


class FloatMessage:
    """A message whose arguments are all float32: header precomputed, floats cast in one go."""

    def __init__(self, address: str, n_floats: int) -> None:
        self.address = address
        self.n_floats = n_floats
        self.header = osc_string(address) + osc_string("," + "f" * n_floats)
        self.size = len(self.header) + 4 * n_floats

    def encode(self, values: np.ndarray) -> bytes:
        flat = np.asarray(values).reshape(-1)
        if flat.size != self.n_floats:
            raise ValueError(f"{self.address} takes {self.n_floats} floats, got {flat.size}")
        return self.header + flat.astype(_BIG_ENDIAN_F32).tobytes()


def encode_bundle(timetag: int, elements: list[bytes]) -> bytes:
    """A bundle: '#bundle', the timetag, then each element prefixed by its int32 size."""
    parts = [BUNDLE_TAG, timetag.to_bytes(8, "big")]
    for element in elements:
        parts.append(len(element).to_bytes(4, "big"))
        parts.append(element)
    return b"".join(parts)


def bundle_size(element_sizes: list[int]) -> int:
    """Size in bytes of a bundle holding elements of these sizes."""
    return 16 + sum(4 + size for size in element_sizes)


def pack_bundles(timetag: int, elements: list[bytes], max_bytes: int, lead: bytes | None = None) -> list[bytes]:
    """Split elements greedily, in order, into as few bundles of ≤ max_bytes as possible.

    `lead` (e.g. the frame-index message) opens every bundle, so a receiver can tell which frame
    each part of a split frame belongs to.
    """
    opening = [lead] if lead is not None else []
    empty_size = bundle_size([len(element) for element in opening])
    bundles: list[bytes] = []
    current: list[bytes] = list(opening)
    current_size = empty_size
    for element in elements:
        grown = current_size + 4 + len(element)
        if grown > max_bytes:
            if len(current) == len(opening):
                raise ValueError(f"one OSC message ({len(element)} B) cannot fit in {max_bytes} B")
            bundles.append(encode_bundle(timetag, current))
            current, grown = list(opening), empty_size + 4 + len(element)
        current.append(element)
        current_size = grown
    if len(current) > len(opening) or not bundles:
        bundles.append(encode_bundle(timetag, current))
    return bundles


@dataclass(frozen=True)
class OscMessage:
    """One decoded message; `timetag` is that of the enclosing bundle (IMMEDIATELY if none)."""

    address: str
    type_tags: str
    args: tuple
    timetag: int = IMMEDIATELY


def _read_string(data: bytes, offset: int) -> tuple[str, int]:
    end = data.find(b"\x00", offset)
    if end < 0:
        raise OscDecodeError("unterminated OSC string")
    padded_end = end + 4 - (end - offset) % 4
    if padded_end > len(data) or data[end:padded_end].strip(b"\x00"):
        raise OscDecodeError("bad OSC string padding")
    try:
        return data[offset:end].decode("utf-8"), padded_end
    except UnicodeDecodeError as error:
        raise OscDecodeError("OSC string is not UTF-8") from error


def decode_message(data: bytes, timetag: int = IMMEDIATELY) -> OscMessage:
    """Decode one message with the types i f d h s T F N; anything else is an OscDecodeError."""
    if len(data) % 4 or not data.startswith(b"/"):
        raise OscDecodeError("not an OSC message")
    address, offset = _read_string(data, 0)
    if offset == len(data):  # OSC 1.0 allows a missing type tag string: no arguments
        return OscMessage(address, "", (), timetag)
    tags, offset = _read_string(data, offset)
    if not tags.startswith(","):
        raise OscDecodeError("type tag string must start with ','")
    args: list = []
    for tag in tags[1:]:
        if tag in "if":
            if offset + 4 > len(data):
                raise OscDecodeError("truncated argument")
            args.append(struct.unpack_from(">i" if tag == "i" else ">f", data, offset)[0])
            offset += 4
        elif tag in "dh":
            if offset + 8 > len(data):
                raise OscDecodeError("truncated argument")
            args.append(struct.unpack_from(">d" if tag == "d" else ">q", data, offset)[0])
            offset += 8
        elif tag == "s":
            text, offset = _read_string(data, offset)
            args.append(text)
        elif tag in "TF":
            args.append(tag == "T")
        elif tag == "N":
            args.append(None)
        else:
            raise OscDecodeError(f"unsupported type tag {tag!r}")
    if offset != len(data):
        raise OscDecodeError("trailing bytes after the arguments")
    return OscMessage(address, tags[1:], tuple(args), timetag)


def decode_packet(data: bytes, max_depth: int = 4) -> list[OscMessage]:
    """All messages of a packet (a message or a bundle, nested at most `max_depth` deep)."""
    if data.startswith(b"/"):
        return [decode_message(data)]
    if not data.startswith(BUNDLE_TAG) or len(data) < 16:
        raise OscDecodeError("neither an OSC message nor a bundle")
    if max_depth <= 0:
        raise OscDecodeError("bundles nested too deep")
    timetag = int.from_bytes(data[8:16], "big")
    messages: list[OscMessage] = []
    offset = 16
    while offset < len(data):
        if offset + 4 > len(data):
            raise OscDecodeError("truncated bundle element size")
        size = int.from_bytes(data[offset:offset + 4], "big", signed=True)
        offset += 4
        if size <= 0 or size % 4 or offset + size > len(data):
            raise OscDecodeError("bad bundle element size")
        element = data[offset:offset + size]
        offset += size
        if element.startswith(b"/"):
            messages.append(decode_message(element, timetag))
        else:
            messages.extend(decode_packet(element, max_depth - 1))
    return messages
