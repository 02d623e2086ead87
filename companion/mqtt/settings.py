"""Broker URLs: ``mqtt://[user:pass@]host[:port][/prefix]`` and ``mqtts://`` with TLS options.

``user`` and ``pass`` are percent-decoded (write ``%40`` for ``@``, ``%3A`` for ``:``). The path is
the topic prefix, one or more topic levels (``/site-a/fleet`` -> ``site-a/fleet``); without one
the prefix is :data:`DEFAULT_PREFIX`. Default ports: 1883 for ``mqtt``, 8883 for ``mqtts``.

TLS (``mqtts://`` only) verifies the broker's certificate against ``ca_file`` (or the system's
CAs when none is given) and its host name; ``insecure=True`` skips only the host-name check, as
``mosquitto_sub --insecure`` does. ``cert_file``/``key_file`` present a client certificate.
"""

from __future__ import annotations

import re
import ssl
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

SCHEMES = ("mqtt", "mqtts")
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
DEFAULT_PREFIX = "binn-hho"
_LEVEL = re.compile(r"^[A-Za-z0-9_.\-]+$")


class BrokerUrlError(ValueError):
    """A broker URL or TLS option is malformed; the message names the URL and what is wrong."""


def validate_prefix(prefix: str) -> str:
    """A topic prefix: ``/``-separated levels of letters, digits, ``_ . -`` (no wildcards,
    no ``$``, no empty level). Returns it; raises :class:`BrokerUrlError`."""
    levels = prefix.split("/")
    bad = [lv for lv in levels if not _LEVEL.match(lv)]
    if not prefix or bad:
        raise BrokerUrlError(
            f"topic prefix {prefix!r}: each level must be letters, digits, '_', '.' or '-'"
            + (f" (bad level {bad[0]!r})" if bad else "")
        )
    return prefix


@dataclass(frozen=True)
class TlsOptions:
    """TLS settings of an ``mqtts://`` connection (paths to PEM files)."""

    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None
    insecure: bool = False
    """Skip the broker host-name check (the certificate chain is still verified)."""

    def __post_init__(self) -> None:
        for name in ("ca_file", "cert_file", "key_file"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                object.__setattr__(self, name, Path(value))
        if self.key_file is not None and self.cert_file is None:
            raise BrokerUrlError("TLS key_file given without cert_file")
        if not isinstance(self.insecure, bool):
            raise BrokerUrlError(f"TLS insecure must be a bool, got {self.insecure!r}")

    def context(self) -> ssl.SSLContext:
        """A client SSL context; raises :class:`BrokerUrlError` naming an unreadable file."""
        for name in ("ca_file", "cert_file", "key_file"):
            path = getattr(self, name)
            if path is not None and not path.is_file():
                raise BrokerUrlError(f"TLS {name} {str(path)!r} does not exist or is not a file")
        try:
            ctx = ssl.create_default_context(
                cafile=str(self.ca_file) if self.ca_file is not None else None
            )
        except ssl.SSLError as exc:
            raise BrokerUrlError(
                f"TLS ca_file {str(self.ca_file)!r}: not a PEM CA file ({exc})"
            ) from None
        if self.cert_file is not None:
            try:
                ctx.load_cert_chain(
                    str(self.cert_file), str(self.key_file) if self.key_file else None
                )
            except ssl.SSLError as exc:
                raise BrokerUrlError(
                    f"TLS cert_file {str(self.cert_file)!r} / key_file {str(self.key_file)!r}: "
                    f"not a matching PEM certificate and key ({exc})"
                ) from None
        ctx.check_hostname = not self.insecure
        return ctx


@dataclass(frozen=True)
class BrokerSettings:
    """Where the broker is and how to log in. ``password`` never appears in ``repr`` or logs."""

    host: str
    port: int
    prefix: str = DEFAULT_PREFIX
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: TlsOptions | None = None

    def __post_init__(self) -> None:
        if not self.host:
            raise BrokerUrlError("broker host must not be empty")
        if not (isinstance(self.port, int) and 0 < self.port < 65536):
            raise BrokerUrlError(f"broker port must be in 1..65535, got {self.port!r}")
        validate_prefix(self.prefix)
        if self.password is not None and self.username is None:
            raise BrokerUrlError("a broker password needs a user name")

    @property
    def scheme(self) -> str:
        return "mqtts" if self.tls is not None else "mqtt"

    @property
    def display_url(self) -> str:
        """The URL with the password masked, for messages and logs."""
        auth = (
            f"{self.username}:***@"
            if self.password
            else (f"{self.username}@" if self.username else "")
        )
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{auth}{host}:{self.port}/{self.prefix}"

    def ssl_context(self) -> ssl.SSLContext | None:
        return self.tls.context() if self.tls is not None else None


def parse_broker_url(url: str, *, tls: TlsOptions | None = None) -> BrokerSettings:
    """Parse ``mqtt://`` / ``mqtts://`` URLs (see the module docstring).

    ``tls`` is only allowed with ``mqtts://``; ``mqtts://`` without it verifies against the
    system's CAs. Raises :class:`BrokerUrlError` naming the URL and the problem.
    """
    if not isinstance(url, str) or not url.strip():
        raise BrokerUrlError(f"broker URL must be a non-empty string, got {url!r}")
    text = url.strip()
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError as exc:
        raise BrokerUrlError(f"{_masked(text)}: {exc}") from None
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise BrokerUrlError(
            f"{_masked(text)}: scheme must be mqtt:// or mqtts://, got {parts.scheme + '://' if parts.scheme else 'none'}"
        )
    if parts.query or parts.fragment:
        raise BrokerUrlError(f"{_masked(text)}: unexpected '?' or '#' part (TLS options are flags)")
    if not parts.hostname:
        raise BrokerUrlError(f"{_masked(text)}: no host")
    if tls is not None and scheme != "mqtts":
        raise BrokerUrlError(f"{_masked(text)}: TLS options need an mqtts:// URL")
    prefix = parts.path.strip("/") or DEFAULT_PREFIX
    try:
        validate_prefix(prefix)
    except BrokerUrlError as exc:
        raise BrokerUrlError(f"{_masked(text)}: {exc}") from None
    username = unquote(parts.username) if parts.username is not None else None
    password = unquote(parts.password) if parts.password is not None else None
    if username == "":
        raise BrokerUrlError(f"{_masked(text)}: empty user name")
    return BrokerSettings(
        host=parts.hostname,
        port=port if port is not None else DEFAULT_PORTS[scheme],
        prefix=prefix,
        username=username,
        password=password,
        tls=(tls or TlsOptions()) if scheme == "mqtts" else None,
    )


def _masked(url: str) -> str:
    """``url`` with any password replaced by ``***``."""
    return re.sub(r"(://[^:/@]*:)[^@/]*@", r"\1***@", url)
