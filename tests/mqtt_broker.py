"""A real Mosquitto broker for tests: its own config in a temp dir, a free 127.0.0.1 port.

::

    broker = MosquittoBroker(tmp_path, users={"alice": "secret"})
    broker.start()               # bounded wait until it accepts TCP connections
    broker.url(user="alice")     # 'mqtt://alice:secret@127.0.0.1:PORT/test'
    broker.restart()             # same port, same config
    broker.stop()

Never port 1883 (the Debian package may run a system broker there): the port comes from the
kernel's ephemeral range. ``tls=TlsMaterial.generate(dir)`` makes a TLS listener with a throwaway
CA made with the ``cryptography`` package; ``require_certificate=True`` asks clients for a
certificate signed by that CA.
"""

from __future__ import annotations

import datetime as dt
import getpass
import ipaddress
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 5.0


def find_executable(name: str) -> str:
    """Path of a Mosquitto executable (``/usr/sbin`` is often not on a user's PATH)."""
    found = shutil.which(name) or next(
        (str(p) for d in ("/usr/sbin", "/usr/bin") if (p := Path(d) / name).is_file()), None
    )
    if found is None:
        raise RuntimeError(
            f"{name} not found: install the Debian package 'mosquitto' "
            "(bash scripts/test.sh does that when it is missing)"
        )
    return found


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (never 1883)."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port != 1883:
            return port


@dataclass(frozen=True)
class TlsMaterial:
    """PEM files of a throwaway CA, a server certificate it signed and a client certificate."""

    ca_file: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path

    @classmethod
    def generate(
        cls, directory: Path, *, server_names: tuple[str, ...] = ("localhost",)
    ) -> TlsMaterial:
        """Write the files into ``directory``. The server certificate holds ``server_names`` as
        DNS names and 127.0.0.1 as an IP address unless ``server_names`` is given without it."""
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        directory.mkdir(parents=True, exist_ok=True)
        now = dt.datetime.now(dt.UTC)

        def name(common: str) -> x509.Name:
            return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)])

        def write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
            path.write_bytes(
                key.private_bytes(
                    serialization.Encoding.PEM,
                    serialization.PrivateFormat.PKCS8,
                    serialization.NoEncryption(),
                )
            )
            path.chmod(0o600)

        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name("binn-hho test CA"))
            .issuer_name(name("binn-hho test CA"))
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(ca_key, hashes.SHA256())
        )

        def leaf(
            common: str, sans: list[x509.GeneralName], usage
        ) -> tuple[bytes, ec.EllipticCurvePrivateKey]:
            key = ec.generate_private_key(ec.SECP256R1())
            builder = (
                x509.CertificateBuilder()
                .subject_name(name(common))
                .issuer_name(ca_cert.subject)
                .public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5))
                .not_valid_after(now + dt.timedelta(days=1))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            )
            if sans:
                builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
            cert = builder.sign(ca_key, hashes.SHA256())
            return cert.public_bytes(serialization.Encoding.PEM), key

        sans: list[x509.GeneralName] = [x509.DNSName(n) for n in server_names]
        if server_names == ("localhost",):
            sans.append(x509.IPAddress(ipaddress.ip_address("127.0.0.1")))
        server_pem, server_key = leaf(server_names[0], sans, ExtendedKeyUsageOID.SERVER_AUTH)
        client_pem, client_key = leaf("binn-hho test client", [], ExtendedKeyUsageOID.CLIENT_AUTH)

        material = cls(
            ca_file=directory / "ca.pem",
            server_cert=directory / "server.pem",
            server_key=directory / "server.key",
            client_cert=directory / "client.pem",
            client_key=directory / "client.key",
        )
        material.ca_file.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
        material.server_cert.write_bytes(server_pem)
        write_key(server_key, material.server_key)
        material.client_cert.write_bytes(client_pem)
        write_key(client_key, material.client_key)
        return material


class MosquittoBroker:
    """One ``mosquitto`` process with its own config, password file and log in ``workdir``.

    ``users`` maps user names to passwords; when given, anonymous clients are refused.
    """

    def __init__(
        self,
        workdir: Path,
        *,
        users: dict[str, str] | None = None,
        tls: TlsMaterial | None = None,
        require_certificate: bool = False,
        prefix: str = "test",
    ) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.users = dict(users or {})
        self.tls = tls
        self.require_certificate = require_certificate
        self.prefix = prefix
        self.port = free_port()
        self.config_file = self.workdir / "mosquitto.conf"
        self.log_file = self.workdir / "mosquitto.log"
        self._process: subprocess.Popen[bytes] | None = None
        self._write_config()

    # --- configuration -------------------------------------------------------------------

    def _write_config(self) -> None:
        lines = [
            f"listener {self.port} 127.0.0.1",
            "persistence false",
            f"log_dest file {self.log_file}",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_type information",
            "connection_messages true",
            # As root, mosquitto would switch to the 'mosquitto' user, who cannot read our files.
            f"user {getpass.getuser()}",
            "max_queued_messages 10000",
        ]
        if self.users:
            password_file = self.workdir / "passwords"
            password_file.write_text("")
            password_file.chmod(0o600)
            passwd = find_executable("mosquitto_passwd")
            for user, password in self.users.items():
                subprocess.run(
                    [passwd, "-b", str(password_file), user, password],
                    check=True,
                    capture_output=True,
                    timeout=10,
                )
            lines += ["allow_anonymous false", f"password_file {password_file}"]
        else:
            lines.append("allow_anonymous true")
        if self.tls is not None:
            lines += [
                f"cafile {self.tls.ca_file}",
                f"certfile {self.tls.server_cert}",
                f"keyfile {self.tls.server_key}",
                f"require_certificate {'true' if self.require_certificate else 'false'}",
            ]
        self.config_file.write_text("\n".join(lines) + "\n")

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def start(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Start mosquitto and wait (at most ``timeout_s``) until it accepts connections."""
        if self.running:
            return
        self._process = subprocess.Popen(
            [find_executable("mosquitto"), "-c", str(self.config_file)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                stderr = (
                    self._process.stderr.read().decode(errors="replace")
                    if self._process.stderr
                    else ""
                )
                self._process = None
                raise RuntimeError(
                    f"mosquitto exited at start (port {self.port}): {stderr.strip()}\n{self.log_tail()}"
                )
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.02)
        self.stop()
        raise RuntimeError(
            f"mosquitto did not accept connections on port {self.port} within {timeout_s} s"
        )

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGTERM, then SIGKILL if it has not exited within ``timeout_s``. Idempotent."""
        self._end(signal.SIGTERM, timeout_s)

    def kill(self) -> None:
        """Abrupt end (SIGKILL), as when the broker's machine dies."""
        self._end(signal.SIGKILL, STOP_TIMEOUT_S)

    def _end(self, sig: signal.Signals, timeout_s: float) -> None:
        process, self._process = self._process, None
        if process is None:
            return
        if process.poll() is None:
            process.send_signal(sig)
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=timeout_s)
        if process.stderr is not None:
            process.stderr.close()

    def restart(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Stop and start again on the same port with the same config."""
        self.stop()
        self.start(timeout_s)

    # --- helpers -------------------------------------------------------------------------

    def url(
        self, *, user: str | None = None, password: str | None = None, prefix: str | None = None
    ) -> str:
        """``mqtt://`` (or ``mqtts://`` with TLS) URL of this broker; ``password`` defaults to the
        user's configured one."""
        scheme = "mqtts" if self.tls is not None else "mqtt"
        auth = ""
        if user is not None:
            secret = self.users.get(user, "") if password is None else password
            auth = f"{quote(user, safe='')}:{quote(secret, safe='')}@"
        return f"{scheme}://{auth}127.0.0.1:{self.port}/{prefix or self.prefix}"

    def log_tail(self, lines: int = 20) -> str:
        if not self.log_file.exists():
            return ""
        return "\n".join(self.log_file.read_text(errors="replace").splitlines()[-lines:])

    def __enter__(self) -> MosquittoBroker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


__all__ = ["MosquittoBroker", "TlsMaterial", "find_executable", "free_port"]
