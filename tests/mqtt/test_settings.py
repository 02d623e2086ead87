"""Broker URLs and TLS options."""

from __future__ import annotations

import ssl
from pathlib import Path

import pytest

from companion.mqtt import BrokerSettings, BrokerUrlError, TlsOptions, parse_broker_url
from tests.mqtt_broker import TlsMaterial


def test_plain_url_with_credentials_port_and_prefix():
    s = parse_broker_url("mqtt://alice:p%40ss%3Aword@broker.example:1884/site-a/fleet")
    assert (s.host, s.port, s.prefix, s.username, s.password) == (
        "broker.example",
        1884,
        "site-a/fleet",
        "alice",
        "p@ss:word",
    )
    assert s.tls is None and s.scheme == "mqtt"
    assert "p@ss" not in repr(s) and "p@ss" not in s.display_url
    assert s.display_url == "mqtt://alice:***@broker.example:1884/site-a/fleet"


def test_defaults_port_and_prefix():
    s = parse_broker_url("mqtt://127.0.0.1")
    assert (s.port, s.prefix, s.username) == (1883, "binn-hho", None)
    t = parse_broker_url("mqtts://[::1]/x")
    assert (t.host, t.port, t.scheme) == ("::1", 8883, "mqtts")
    assert t.tls == TlsOptions()
    assert t.display_url == "mqtts://[::1]:8883/x"


@pytest.mark.parametrize(
    ("url", "needle"),
    [
        ("http://h:1/p", "scheme must be mqtt:// or mqtts://"),
        ("h:1883", "scheme"),
        ("mqtt://:1883/p", "no host"),
        ("mqtt://h:99999/p", "Port out of range"),
        ("mqtt://h:abc/p", "Port could not be cast"),
        ("mqtt://h/a/+/b", "topic prefix"),
        ("mqtt://h/a//b", "topic prefix"),
        ("mqtt://h/$SYS", "topic prefix"),
        ("mqtt://h/p?ca=x", "unexpected"),
        ("mqtt://:pw@h/p", "empty user name"),
        ("", "non-empty"),
    ],
)
def test_bad_urls_name_the_problem(url, needle):
    with pytest.raises(BrokerUrlError) as info:
        parse_broker_url(url)
    assert needle in str(info.value)


def test_password_is_masked_in_errors():
    with pytest.raises(BrokerUrlError) as info:
        parse_broker_url("mqtt://alice:topsecret@h:1883/a/+")
    assert "topsecret" not in str(info.value)


def test_tls_options_need_mqtts():
    with pytest.raises(BrokerUrlError, match="need an mqtts"):
        parse_broker_url("mqtt://h/p", tls=TlsOptions(insecure=True))


def test_tls_context_from_generated_material(tmp_path: Path):
    m = TlsMaterial.generate(tmp_path)
    opts = TlsOptions(ca_file=m.ca_file, cert_file=m.client_cert, key_file=m.client_key)
    ctx = parse_broker_url("mqtts://127.0.0.1:8883/p", tls=opts).ssl_context()
    assert isinstance(ctx, ssl.SSLContext) and ctx.check_hostname
    assert ctx.verify_mode == ssl.CERT_REQUIRED
    assert not TlsOptions(ca_file=m.ca_file, insecure=True).context().check_hostname


def test_tls_bad_files_are_named(tmp_path: Path):
    missing = tmp_path / "nope.pem"
    with pytest.raises(BrokerUrlError, match=r"nope\.pem"):
        TlsOptions(ca_file=missing).context()
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate")
    with pytest.raises(BrokerUrlError, match=r"junk\.pem"):
        TlsOptions(ca_file=junk).context()
    with pytest.raises(BrokerUrlError, match="key_file given without cert_file"):
        TlsOptions(key_file=junk)


def test_settings_validate_fields():
    with pytest.raises(BrokerUrlError, match="port"):
        BrokerSettings(host="h", port=0)
    with pytest.raises(BrokerUrlError, match="password needs a user"):
        BrokerSettings(host="h", port=1, password="x")
