"""Real Mosquitto brokers for the MQTT tests (see tests/mqtt_broker.py); always stopped."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.mqtt_broker import MosquittoBroker, TlsMaterial

USERS = {"alice": "s3cret:pw@1", "bob": "hunter2"}


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    """An anonymous broker on a free 127.0.0.1 port."""
    b = MosquittoBroker(tmp_path / "broker")
    b.start()
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def auth_broker(tmp_path: Path) -> Iterator[MosquittoBroker]:
    """A broker that wants a user name and password (``USERS``)."""
    b = MosquittoBroker(tmp_path / "auth-broker", users=USERS)
    b.start()
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture(scope="session")
def tls_material(tmp_path_factory: pytest.TempPathFactory) -> TlsMaterial:
    return TlsMaterial.generate(tmp_path_factory.mktemp("tls"))
