"""Connection URLs: where a MAVLink link goes.

Accepted forms (``HOST`` may be a name, an IPv4 address or a bracketed IPv6 address):

============================  ===============================================================
``udpin://HOST:PORT``         bind a UDP socket and answer whoever sends to it (PX4 SITL's
                              offboard API port: ``udpin://0.0.0.0:14540``)
``udpout://HOST:PORT``        send UDP datagrams to a listening vehicle
``tcpin://HOST:PORT``         listen for TCP connections (each client is a peer)
``tcpout://HOST:PORT``        connect to a TCP server (ArduPilot SITL: ``tcpout://127.0.0.1:5760``),
                              reconnecting with backoff
``serial://PATH:BAUD``        a serial device, e.g. ``serial:///dev/ttyACM0:57600``
``udpin:HOST:PORT``           pymavlink spelling of ``udpin://``
``udpout:HOST:PORT``          pymavlink spelling of ``udpout://``
``udp:HOST:PORT``             pymavlink: same as ``udpin:``
``tcp:HOST:PORT``             pymavlink: same as ``tcpout://``
``tcpin:HOST:PORT``           pymavlink spelling of ``tcpin://``
============================  ===============================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

KINDS = ("udpin", "udpout", "tcpin", "tcpout", "serial")
_PYMAVLINK_ALIASES = {
    "udpin": "udpin",
    "udpout": "udpout",
    "udp": "udpin",
    "tcp": "tcpout",
    "tcpin": "tcpin",
}
_HOST_PORT = re.compile(r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<host>[^:\[\]/\s]+)):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(?P<path>/?[^:\s]+):(?P<baud>\d+)$")


class LinkUrlError(ValueError):
    """A connection URL is malformed; the message names the URL and what is wrong."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL. ``host``/``port`` for network kinds, ``path``/``baud`` for serial."""

    kind: str
    url: str
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def is_stream(self) -> bool:
        """True for byte-stream links (TCP, serial), False for datagram links (UDP)."""
        return self.kind in ("tcpin", "tcpout", "serial")


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL (see the module docstring); raises :class:`LinkUrlError`."""
    if not isinstance(url, str) or not url.strip():
        raise LinkUrlError(f"connection URL must be a non-empty string, got {url!r}")
    text = url.strip()
    if "://" in text:
        scheme, rest = text.split("://", 1)
        kind = scheme.lower()
        if kind not in KINDS:
            raise LinkUrlError(
                f"{url!r}: unknown scheme {scheme!r}; use one of "
                + ", ".join(f"{k}://" for k in KINDS)
            )
    elif ":" in text:
        scheme, rest = text.split(":", 1)
        kind = _PYMAVLINK_ALIASES.get(scheme.lower(), "")
        if not kind:
            raise LinkUrlError(
                f"{url!r}: unknown connection type {scheme!r}; use udpin://HOST:PORT, "
                "udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT, serial://PATH:BAUD "
                "or the pymavlink forms udpin:, udpout:, udp:, tcp:, tcpin:"
            )
    else:
        raise LinkUrlError(
            f"{url!r}: not a connection URL; expected e.g. udpin://0.0.0.0:14540 or "
            "tcpout://127.0.0.1:5760"
        )
    if kind == "serial":
        m = _SERIAL.match(rest)
        if not m:
            raise LinkUrlError(
                f"{url!r}: serial URLs are serial://PATH:BAUD, e.g. serial:///dev/ttyACM0:57600"
            )
        baud = int(m["baud"])
        if baud <= 0:
            raise LinkUrlError(f"{url!r}: baud rate must be positive, got {baud}")
        return Endpoint(kind=kind, url=text, path=m["path"], baud=baud)
    m = _HOST_PORT.match(rest)
    if not m:
        raise LinkUrlError(f"{url!r}: expected HOST:PORT after the scheme, got {rest!r}")
    port = int(m["port"])
    if not 0 <= port < 65536 or (port == 0 and kind not in ("udpin", "tcpin")):
        raise LinkUrlError(
            f"{url!r}: port must be in 1..65535 (0, any free port, only for udpin/tcpin), "
            f"got {port}"
        )
    host = m["v6"] or m["host"]
    return Endpoint(kind=kind, url=text, host=host, port=port)
