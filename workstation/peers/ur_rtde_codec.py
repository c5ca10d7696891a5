"""RTDE on the wire, for the UR peer: package framing, recipes and one client connection.

A package is ``uint16 size`` (including the 3-byte header), ``uint8 type``, then the payload, all
big-endian. A data package carries a ``uint8`` recipe id and then the recipe's fields in order.
"""

from __future__ import annotations

import socket
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

from workstation.hardware.ur_protocol import TYPE_FORMATS

HEADER = struct.Struct(">HB")
"""Package header: size [bytes, header included], type."""


def package(ptype: int, payload: bytes) -> bytes:
    """One package of type ``ptype`` around ``payload``."""
    return HEADER.pack(len(payload) + 3, ptype) + payload


def read_package(sock: socket.socket) -> tuple[int, bytes] | None:
    """The next package's (type, payload); None once the connection is closed or fails."""
    head = recv_exact(sock, 3)
    if head is None:
        return None
    size, ptype = HEADER.unpack(head)
    payload = recv_exact(sock, size - 3) if size > 3 else b""
    if payload is None:
        return None
    return ptype, payload


def recv_exact(sock: socket.socket, n: int) -> bytes | None:
    """Exactly ``n`` bytes from ``sock``; None if it closes or fails first."""
    buf = bytearray()
    while len(buf) < n:
        try:
            chunk = sock.recv(n - len(buf))
        except OSError:
            return None
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def setup_reply(protocol: int, rid: int, types: list[str]) -> bytes:
    """The payload answering a recipe setup: the recipe id (protocol ≥ 2) and the field types."""
    return (struct.pack(">B", rid) if protocol >= 2 else b"") + ",".join(types).encode()


_REGISTER_TABLES = (
    ("output_int_register_", "out_int"),
    ("output_double_register_", "out_double"),
    ("input_int_register_", "in_int"),
    ("input_double_register_", "in_double"),
)


def field_source(name: str) -> tuple[str, int]:
    """Where an output field's value comes from: (key in the values dict, index or -1)."""
    for prefix, table in _REGISTER_TABLES:
        if name.startswith(prefix):
            return table, int(name[len(prefix) :])
    return name, -1


@dataclass
class Recipe:
    """One recipe: its id, field names and RTDE types, and the struct of a data payload."""

    rid: int
    names: list[str]
    types: list[str]
    fmt: struct.Struct
    sources: list[tuple[str, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sources = [field_source(n) for n in self.names]


def recipe_struct(types: list[str]) -> struct.Struct:
    """The struct of a data payload: the recipe id, then fields of these (known) types."""
    return struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))


def pack_recipe(recipe: Recipe, values: dict[str, Any]) -> bytes:
    """One output data payload: recipe id + the fields in recipe order (unmodelled fields are 0)."""
    flat: list[Any] = [recipe.rid]
    for (key, idx), typ in zip(recipe.sources, recipe.types, strict=True):
        v = values.get(key)
        if idx >= 0 and v is not None:
            v = v[idx]
        if typ.startswith("VECTOR"):
            flat.extend(v if v is not None else [0] * int(TYPE_FORMATS[typ][0]))
        else:
            flat.append(v if v is not None else 0)
    return recipe.fmt.pack(*flat)


@dataclass
class RtdeConn:
    """One RTDE client: its socket, protocol version, output recipe and rate divider, input recipes."""

    sock: socket.socket
    addr: tuple[str, int]
    send_lock: threading.Lock = field(default_factory=threading.Lock)
    protocol: int = 1
    output: Recipe | None = None
    divider: int = 1
    started: bool = False
    inputs: dict[int, Recipe] = field(default_factory=dict)
    closed: bool = False

    def send(self, data: bytes, *, blocking: bool = True) -> bool:
        """Send one package; with ``blocking=False`` drop it (False) if the socket buffer is full."""
        with self.send_lock:
            if self.closed:
                return False
            try:
                if blocking:
                    self.sock.sendall(data)
                    return True
                n = self.sock.send(data, socket.MSG_DONTWAIT)
                if n < len(data):  # a partial write must complete, or the stream is corrupt
                    self.sock.sendall(data[n:])
                return True
            except BlockingIOError:
                return False
            except OSError:
                self.closed = True
                return False
