"""``python -m companion.mqtt watch``: a real process against a real broker."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from companion.mqtt import Backoff, BrokerConnection, TopicLayout, parse_broker_url
from companion.mqtt.cli import main
from tests.mqtt.aio import run
from tests.mqtt.payloads import obstacle_bytes
from tests.mqtt_broker import MosquittoBroker

ROOT = Path(__file__).resolve().parents[2]


def watch(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "companion.mqtt", "watch", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def publish(url: str, track_id: str) -> None:
    async def main():
        settings = parse_broker_url(url)
        async with BrokerConnection(
            settings, client_id="cli-pub", backoff=Backoff(0.05, 0.2)
        ) as pub:
            assert await pub.publish(
                TopicLayout(settings.prefix).obstacle(track_id),
                obstacle_bytes(time.time(), id=track_id),
            )

    run(main())


def wait_ready(process: subprocess.Popen[str]) -> dict:
    assert process.stdout is not None
    line = process.stdout.readline()  # bounded by the broker's connect timeout in the child
    return json.loads(line)


def test_watch_prints_tracks_as_json_lines(auth_broker: MosquittoBroker):
    url = auth_broker.url(user="alice")
    process = watch(url, "--count", "1", "--unit-m", "10", "--duration", "20")
    try:
        assert wait_ready(process)["event"] == "ready"
        publish(url, "r7")
        out, err = process.communicate(timeout=20)
    finally:
        process.kill()
    assert process.returncode == 0, err
    event = json.loads(out.strip().splitlines()[-1])
    assert (
        event["event"] == "track"
        and event["id"] == "r7"
        and event["position"] == [100.0, 200.0, 50.0]
    )
    stats = json.loads(err.strip().splitlines()[-1])
    assert stats["accepted"] == 1 and stats["rejected"] == {}


def test_a_wrong_password_is_one_clear_line_and_exit_2(auth_broker: MosquittoBroker):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.mqtt",
            "watch",
            auth_broker.url(user="alice", password="wrong"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("companion.mqtt: error:")]
    assert len(lines) == 1 and "refused user 'alice'" in lines[0]
    assert "Traceback" not in result.stderr and "wrong" not in result.stderr


def test_bad_url_and_missing_tls_file_exit_2_naming_the_problem(tmp_path: Path, capsys):
    for args, needle in (
        (["http://127.0.0.1:1/x"], "scheme must be mqtt:// or mqtts://"),
        (["mqtts://127.0.0.1:1/x", "--mqtt-ca", str(tmp_path / "ca.pem")], "ca.pem"),
        (["mqtt://127.0.0.1:1/x", "--mqtt-insecure"], "need an mqtts:// URL"),
        (["mqtt://127.0.0.1:1/x", "--count", "0"], "--count must be at least 1"),
        (["mqtt://127.0.0.1:1/x", "--scenario", str(tmp_path / "none.toml")], "none.toml"),
    ):
        assert main(["watch", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("companion.mqtt: error: ") and needle in err and err.count("\n") == 1


def test_ctrl_c_and_sigterm_stop_the_watcher_cleanly(broker: MosquittoBroker):
    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        process = watch(broker.url())
        try:
            assert wait_ready(process)["event"] == "ready"
            process.send_signal(sig)
            _, err = process.communicate(timeout=15)
        finally:
            process.kill()
        assert process.returncode == code, err
        assert "Traceback" not in err
        assert json.loads(err.strip().splitlines()[-1])["connects"] == 1
    assert broker.log_tail(50).count("Client watch-") >= 2
