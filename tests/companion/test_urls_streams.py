"""Connection URL parsing and bounded message streams."""

from __future__ import annotations

import asyncio

import pytest

from companion.streams import MessageStream, StreamClosed
from companion.urls import LinkUrlError, parse_url


@pytest.mark.parametrize(
    ("url", "kind", "host", "port"),
    [
        ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
        ("udpout://127.0.0.1:14550", "udpout", "127.0.0.1", 14550),
        ("tcpin://0.0.0.0:5760", "tcpin", "0.0.0.0", 5760),
        ("tcpout://localhost:5760", "tcpout", "localhost", 5760),
        ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
        ("udpout:10.0.0.2:14550", "udpout", "10.0.0.2", 14550),
        ("udp:127.0.0.1:14550", "udpin", "127.0.0.1", 14550),
        ("tcp:127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
        ("tcpin:127.0.0.1:5760", "tcpin", "127.0.0.1", 5760),
        ("udpin://[::1]:14540", "udpin", "::1", 14540),
        ("UDPIN://127.0.0.1:0", "udpin", "127.0.0.1", 0),
    ],
)
def test_network_urls(url, kind, host, port):
    e = parse_url(url)
    assert (e.kind, e.host, e.port) == (kind, host, port)
    assert e.is_stream == kind.startswith("tcp")


def test_serial_urls():
    e = parse_url("serial:///dev/ttyACM0:57600")
    assert (e.kind, e.path, e.baud, e.is_stream) == ("serial", "/dev/ttyACM0", 57600, True)


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("", "non-empty"),
        ("localhost:14540", "unknown connection type 'localhost'"),
        ("14540", "not a connection URL"),
        ("http://x:1", "unknown scheme 'http'"),
        ("udpin://127.0.0.1", "expected HOST:PORT"),
        ("udpin://127.0.0.1:99999", "port must be in 1..65535"),
        ("tcpout://127.0.0.1:0", "port must be in 1..65535"),
        ("serial:///dev/ttyUSB0", "serial://PATH:BAUD"),
        ("serial:///dev/ttyUSB0:fast", "serial://PATH:BAUD"),
    ],
)
def test_bad_urls_fail_with_a_clear_message(url, message):
    with pytest.raises(LinkUrlError, match=message):
        parse_url(url)


def test_stream_drops_oldest_and_counts():
    s: MessageStream[int] = MessageStream(maxsize=3)
    for i in range(10):
        s.put(i)
    assert len(s) == 3 and s.dropped == 7 and s.received == 10
    assert [s.get_nowait() for _ in range(3)] == [7, 8, 9]
    assert s.get_nowait() is None


def test_stream_get_is_bounded_and_iteration_ends_on_close():
    async def main():
        s: MessageStream[int] = MessageStream(maxsize=10)
        with pytest.raises(TimeoutError):
            await s.get(0.05)
        assert await s.get_or_none(0.01) is None
        loop = asyncio.get_running_loop()
        loop.call_later(0.02, s.put, 1)
        loop.call_later(0.03, s.put, 2)
        loop.call_later(0.05, s.close)
        got = [x async for x in s]
        assert got == [1, 2]
        with pytest.raises(StreamClosed):
            await s.get(1.0)
        idle: MessageStream[int] = MessageStream(idle_timeout_s=0.05)
        with pytest.raises(TimeoutError):
            async for _ in idle:
                pass

    asyncio.run(main())


def test_stream_close_callback_runs_once():
    closed = []
    s: MessageStream[int] = MessageStream(on_close=closed.append)
    with s:
        s.put(1)
    s.close()
    assert closed == [s]
    s.put(2)  # ignored once closed
    assert s.received == 1
