"""The Mosquitto fixture itself: a real broker on a free port, restartable, always stopped."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from tests.mqtt_broker import MosquittoBroker


def accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def test_start_restart_on_the_same_port_and_stop(tmp_path: Path):
    broker = MosquittoBroker(tmp_path)
    assert broker.port != 1883
    with broker:
        assert broker.running and accepts(broker.port)
        port = broker.port
        broker.restart()
        assert broker.port == port and accepts(port)
        broker.kill()
        assert not broker.running and not accepts(port)
        broker.start()
        assert accepts(port)
    assert not broker.running and not accepts(port)
    assert "mosquitto version" in broker.log_tail()


def test_password_file_is_hashed_and_anonymous_is_off(tmp_path: Path):
    broker = MosquittoBroker(tmp_path, users={"alice": "pw-plain-text"})
    text = (tmp_path / "passwords").read_text()
    assert text.startswith("alice:$") and "pw-plain-text" not in text
    assert "allow_anonymous false" in broker.config_file.read_text()
    assert broker.url(user="alice").startswith("mqtt://alice:pw-plain-text@127.0.0.1:")


def test_a_bad_config_fails_with_the_brokers_own_words(tmp_path: Path):
    broker = MosquittoBroker(tmp_path)
    broker.config_file.write_text(broker.config_file.read_text() + "no_such_option 1\n")
    with pytest.raises(RuntimeError, match="mosquitto exited at start"):
        broker.start()
    assert not broker.running
