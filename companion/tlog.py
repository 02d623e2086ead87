"""Telemetry logs (``.tlog``): what MAVProxy and QGroundControl write and pymavlink's
``mavlogdump.py`` reads.

Each record is the receive/send time as an 8-byte big-endian unsigned integer of microseconds
since the Unix epoch, followed by the raw MAVLink packet exactly as it was on the wire.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends packets to a ``.tlog`` file. ``wall_clock`` gives seconds since the epoch."""

    def __init__(self, path: str | Path, *, wall_clock=time.time) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("ab")
        self._clock = wall_clock
        self.records = 0

    def write(self, packet: bytes | bytearray) -> None:
        """Record one raw MAVLink packet, stamped now."""
        if self._file.closed:
            return
        self._file.write(_STAMP.pack(int(self._clock() * 1e6)) + bytes(packet))
        self.records += 1

    def flush(self) -> None:
        if not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
