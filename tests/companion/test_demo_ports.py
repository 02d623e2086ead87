"""The demo's UDP ports: free, distinct, and outside the kernel's ephemeral range (so that the
emulator's client sockets, opened before the companion binds them, cannot take one)."""

from __future__ import annotations

import random
import socket

from companion.demo import ephemeral_port_range, free_udp_ports


def test_ports_are_free_distinct_and_below_the_ephemeral_range() -> None:
    low, high = ephemeral_port_range()
    assert 1024 <= low <= high <= 65535
    ports = free_udp_ports(6)
    assert len(set(ports)) == 6
    assert all(p < low for p in ports)
    socks = []
    try:
        for p in ports:  # each can be bound right away
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", p))
    finally:
        for s in socks:
            s.close()


def test_a_port_in_use_is_skipped() -> None:
    first = free_udp_ports(1, rng=random.Random(7))[0]
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        held.bind(("127.0.0.1", first))
        ports = free_udp_ports(3, rng=random.Random(7))  # the same draw, first port taken
        assert first not in ports and len(set(ports)) == 3
    finally:
        held.close()
