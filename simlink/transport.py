"""Endpoints: MAVSDK-style URLs and the asyncio UDP/TCP links behind them.

``udpout://HOST:PORT`` sends to HOST:PORT (optionally from a fixed local port:
``udpout://HOST:PORT?local_port=P``, as PX4 SITL sends from 14580+i) and answers whoever
writes to it; ``udpin://HOST:PORT`` listens and answers each peer that has written to it;
``tcpin://HOST:PORT`` accepts TCP clients (ArduPilot SITL style). Received bytes are parsed
per peer by :class:`simlink.mavlink_codec.Parser`; a route ``(link id, peer)`` addresses a
reply to one peer, ``broadcast`` reaches every peer of a link.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from simlink.mavlink_codec import MAVLinkMessage, Parser

log = logging.getLogger(__name__)

SCHEMES = ("udpout", "udpin", "tcpin")
PEER_EXPIRY_S = 10.0
TCP_MAX_BUFFER = 1 << 20

Receive = Callable[[list[MAVLinkMessage], Hashable], None]


class EndpointError(ValueError):
    """An endpoint URL is malformed or cannot be bound; the message says which and why."""


@dataclass(frozen=True)
class EndpointSpec:
    """A parsed endpoint URL."""

    scheme: str
    host: str
    port: int
    local_port: int | None = None

    @classmethod
    def parse(cls, url: str) -> EndpointSpec:
        parts = urlsplit(url)
        if parts.scheme not in SCHEMES:
            raise EndpointError(
                f"endpoint {url!r}: scheme must be one of {', '.join(s + '://' for s in SCHEMES)}"
            )
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or not (0 < port < 65536):
            raise EndpointError(
                f"endpoint {url!r}: expected {parts.scheme}://HOST:PORT with a port in 1..65535"
            )
        query = parse_qs(parts.query)
        local_port = None
        if "local_port" in query:
            if parts.scheme != "udpout":
                raise EndpointError(
                    f"endpoint {url!r}: local_port is only meaningful for udpout://"
                )
            try:
                local_port = int(query["local_port"][0])
            except ValueError:
                raise EndpointError(f"endpoint {url!r}: local_port must be an integer") from None
            if not 0 < local_port < 65536:
                raise EndpointError(f"endpoint {url!r}: local_port must be in 1..65535")
        unknown = set(query) - {"local_port"}
        if unknown:
            raise EndpointError(f"endpoint {url!r}: unknown option {sorted(unknown)[0]!r}")
        return cls(parts.scheme, parts.hostname, port, local_port)

    @property
    def url(self) -> str:
        base = f"{self.scheme}://{self.host}:{self.port}"
        return base + (f"?local_port={self.local_port}" if self.local_port else "")

    @property
    def client_url(self) -> str:
        """The URL a MAVSDK client uses to reach this endpoint."""
        if self.scheme == "udpout":
            return f"udpin://{self.host}:{self.port}"
        if self.scheme == "udpin":
            return f"udpout://{self.host}:{self.port}"
        return f"tcpout://{self.host}:{self.port}"


class Link:
    """Base of one bound endpoint."""

    def __init__(self, spec: EndpointSpec, link_id: int, receive: Receive) -> None:
        self.spec = spec
        self.link_id = link_id
        self._receive = receive
        self.bad_packets = 0

    async def start(self) -> None:
        raise NotImplementedError

    def broadcast(self, data: bytes) -> None:
        raise NotImplementedError

    def send_to(self, peer: Hashable, data: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp error on %s: %r", self.link.spec.url, exc)


class UdpLink(Link):
    """udpout:// or udpin://."""

    def __init__(self, spec: EndpointSpec, link_id: int, receive: Receive) -> None:
        super().__init__(spec, link_id, receive)
        self._transport: asyncio.DatagramTransport | None = None
        self._peers: dict[tuple[str, int], float] = {}
        self._parsers: dict[tuple[str, int], Parser] = {}
        self._remote = (spec.host, spec.port) if spec.scheme == "udpout" else None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self.spec.scheme == "udpout":
            local = (
                "127.0.0.1" if self.spec.host in ("127.0.0.1", "localhost") else "0.0.0.0",
                self.spec.local_port or 0,
            )
        else:
            local = (self.spec.host, self.spec.port)
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=local
            )
        except OSError as exc:
            raise EndpointError(
                f"endpoint {self.spec.url}: cannot bind UDP {local[0]}:{local[1]}: {exc.strerror or exc}"
            ) from None

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[1]

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        addr = (addr[0], addr[1])
        self._peers[addr] = time.monotonic()
        parser = self._parsers.get(addr)
        if parser is None:
            if len(self._parsers) > 64:
                self._parsers.clear()
            parser = self._parsers[addr] = Parser()
        msgs = parser.feed(data)
        self.bad_packets = sum(p.bad_packets for p in self._parsers.values())
        if msgs:
            self._receive(msgs, (self.link_id, addr))

    def _targets(self) -> list[tuple[str, int]]:
        now = time.monotonic()
        stale = [a for a, t in self._peers.items() if now - t > PEER_EXPIRY_S]
        for a in stale:
            del self._peers[a]
        targets = list(self._peers)
        if self._remote is not None and self._remote not in self._peers:
            targets.append(self._remote)
        return targets

    def broadcast(self, data: bytes) -> None:
        if self._transport is None:
            return
        for addr in self._targets():
            self._transport.sendto(data, addr)

    def send_to(self, peer: Hashable, data: bytes) -> None:
        if self._transport is not None:
            self._transport.sendto(data, peer)  # type: ignore[arg-type]

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class _TcpProtocol(asyncio.Protocol):
    def __init__(self, link: TcpLink) -> None:
        self.link = link
        self.parser = Parser()
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.link._clients.add(self)

    def connection_lost(self, exc: Exception | None) -> None:
        self.link._clients.discard(self)

    def data_received(self, data: bytes) -> None:
        msgs = self.parser.feed(data)
        self.link.bad_packets += self.parser.bad_packets
        self.parser.bad_packets = 0
        if msgs:
            self.link._receive(msgs, (self.link.link_id, id(self)))

    def write(self, data: bytes) -> None:
        t = self.transport
        if t is not None and not t.is_closing() and t.get_write_buffer_size() < TCP_MAX_BUFFER:
            t.write(data)


class TcpLink(Link):
    """tcpin://: a TCP server; every connected client is a peer."""

    def __init__(self, spec: EndpointSpec, link_id: int, receive: Receive) -> None:
        super().__init__(spec, link_id, receive)
        self._server: asyncio.base_events.Server | None = None
        self._clients: set[_TcpProtocol] = set()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(
                lambda: _TcpProtocol(self), self.spec.host, self.spec.port
            )
        except OSError as exc:
            raise EndpointError(
                f"endpoint {self.spec.url}: cannot listen on TCP {self.spec.host}:{self.spec.port}: {exc.strerror or exc}"
            ) from None

    def broadcast(self, data: bytes) -> None:
        for c in list(self._clients):
            c.write(data)

    def send_to(self, peer: Hashable, data: bytes) -> None:
        for c in self._clients:
            if id(c) == peer:
                c.write(data)
                return

    def close(self) -> None:
        for c in list(self._clients):
            if c.transport is not None:
                c.transport.close()
        if self._server is not None:
            self._server.close()
            self._server = None


def make_link(spec: EndpointSpec, link_id: int, receive: Receive) -> Link:
    if spec.scheme == "tcpin":
        return TcpLink(spec, link_id, receive)
    return UdpLink(spec, link_id, receive)


def default_endpoints(autopilot: str, instance: int) -> list[str]:
    """SITL port conventions: PX4 instance i sends from 14580+i to 14540+i and from 18570+i to
    a GCS on 14550; ArduPilot instance i serves TCP 5760+10i."""
    if autopilot == "px4":
        return [
            f"udpout://127.0.0.1:{14540 + instance}?local_port={14580 + instance}",
            f"udpout://127.0.0.1:14550?local_port={18570 + instance}",
        ]
    return [f"tcpin://127.0.0.1:{5760 + 10 * instance}"]
