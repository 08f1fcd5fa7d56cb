"""Key material for the links: MAVLink signing keys, Zenoh certificates and passwords.

Two halves:

* **reading** what a configuration names, at start-up, so that a bad key
  file is a settings error naming its field (exit 2) and not a link that
  silently stays unsigned: :func:`read_signing_key` (the ``key_file`` /
  ``auv_key_file`` / ``usv_key_file`` fields), :func:`read_secret_line`
  (a Zenoh password file), :func:`read_dictionary` (Zenoh's user:password
  file), :func:`settings_path` (a file field, relative to its TOML);
* **making** it for a run (the demo, the tests): :func:`new_signing_key`,
  :func:`new_password`, :class:`CertificateAuthority` (a run's own CA and a
  certificate per process, made with ``cryptography``), and
  :func:`write_secret`, which creates a file readable by its owner only
  (0600) *before* anything secret is in it.

Nothing here is committed or shipped: every key, certificate and password
is made at run time into the run's output folder (``gateway.launcher``).
A real installation makes its own with the same functions or with
``openssl`` (README, "Security").
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from protocols.mavlink_codec import MavlinkSigning, parse_signing_key
from protocols.settings import Reader

__all__ = ["CertificateAuthority", "TlsIdentity", "new_password", "new_signing_key", "read_dictionary",
           "read_secret_line", "read_signing_key", "settings_path", "write_secret"]

SECRET_MODE = 0o600
CERT_VALIDITY = datetime.timedelta(days=30)  # a run's certificates: long enough for any mission
CLOCK_SLACK = datetime.timedelta(minutes=5)  # valid from a little before now: clocks differ
LOOPBACK_NAMES = ("127.0.0.1", "localhost")


# -- reading --------------------------------------------------------------------------------------

def settings_path(table: Reader, key: str, base: Path) -> Path | None:
    """A file field: None when absent or empty, else the path (relative to the settings file's folder)."""
    if not table.has(key):
        return None
    text = table.text(key)
    if not text:
        return None
    path = Path(text).expanduser()
    return path if path.is_absolute() else base / path


def _read_text(table: Reader, key: str, path: Path) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise table.fail(key, f"names {str(path)!r}, which cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise table.fail(key, f"names {str(path)!r}, which is not text") from None


def read_signing_key(table: Reader, key: str, base: Path, link_id: int = 0) -> MavlinkSigning | None:
    """The MAVLink signing of a link from a key file field (64 hex digits, one line); None: unsigned."""
    path = settings_path(table, key, base)
    if path is None:
        return None
    text = _read_text(table, key, path)
    try:
        return MavlinkSigning(parse_signing_key(text), link_id=link_id)
    except ValueError as exc:
        raise table.fail(key, f"names {str(path)!r}, which {exc}") from None


def read_secret_line(table: Reader, key: str, path: Path) -> str:
    """A one-line secret (a password) from a file field."""
    text = _read_text(table, key, path).strip()
    if not text or "\n" in text:
        raise table.fail(key, f"names {str(path)!r}, which must hold one non-empty line")
    return text


def read_dictionary(table: Reader, key: str, path: Path) -> dict[str, str]:
    """Zenoh's user/password dictionary (``user:password`` per line), checked as Zenoh would use it."""
    users: dict[str, str] = {}
    for number, line in enumerate(_read_text(table, key, path).splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise table.fail(key, f"names {str(path)!r}, whose line {number} is not 'user:password'")
        if user in users:
            raise table.fail(key, f"names {str(path)!r}, which lists user {user!r} twice")
        users[user] = password
    if not users:
        raise table.fail(key, f"names {str(path)!r}, which lists no user")
    return users


# -- making ---------------------------------------------------------------------------------------

def write_secret(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (0600), whatever the umask."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # the mode is set on an empty file, before the secret is written: never briefly world-readable
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, SECRET_MODE)
    try:
        os.fchmod(fd, SECRET_MODE)  # an existing file keeps its old mode through O_CREAT
        os.write(fd, text.encode())
    finally:
        os.close(fd)
    return path


def new_signing_key() -> str:
    """A fresh MAVLink signing key as a key file holds it: 64 hex digits and a newline."""
    return secrets.token_hex(32) + "\n"


def new_password() -> str:
    """A fresh Zenoh password: 32 URL-safe characters (no ':' , which the dictionary format uses)."""
    return secrets.token_urlsafe(24)


def dictionary_text(users: Mapping[str, str]) -> str:
    return "".join(f"{user}:{password}\n" for user, password in users.items())


@dataclass(frozen=True)
class TlsIdentity:
    """One process's certificate (PEM) and its private key (PEM, PKCS#8, mode 0600)."""

    certificate: Path
    private_key: Path


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _pem_key(key: ec.EllipticCurvePrivateKey) -> str:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption()).decode()


class CertificateAuthority:
    """A run's own CA: it signs one certificate per process, whose common name is the process's user.

    Zenoh's TLS (rustls) checks a listener's certificate against the CA and
    the address connected to (the subject alternative names), and with
    mutual TLS the connecting side's too; Zenoh's access control can then
    name a peer by its certificate's common name, on links opened either way.
    """

    def __init__(self, folder: Path, name: str = "auvgw run CA") -> None:
        self.folder = folder
        self._key = ec.generate_private_key(ec.SECP256R1())
        now = datetime.datetime.now(datetime.UTC)
        self._cert = (
            x509.CertificateBuilder().subject_name(_name(name)).issuer_name(_name(name))
            .public_key(self._key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - CLOCK_SLACK).not_valid_after(now + CERT_VALIDITY)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .sign(self._key, hashes.SHA256()))
        folder.mkdir(parents=True, exist_ok=True)
        # The CA's key stays in memory and is gone with this object: nobody can sign more later.
        self.certificate = folder / "ca.pem"
        self.certificate.write_bytes(self._cert.public_bytes(serialization.Encoding.PEM))

    def issue(self, common_name: str, hosts: Iterable[str] = LOOPBACK_NAMES) -> TlsIdentity:
        """A certificate for ``common_name`` valid for ``hosts`` (IP addresses or DNS names)."""
        key = ec.generate_private_key(ec.SECP256R1())
        names: list[x509.GeneralName] = []
        for host in hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        now = datetime.datetime.now(datetime.UTC)
        cert = (
            x509.CertificateBuilder().subject_name(_name(common_name)).issuer_name(self._cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - CLOCK_SLACK).not_valid_after(now + CERT_VALIDITY)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            # a peer both listens (server) and connects (client, presenting it under mutual TLS)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(self._key, hashes.SHA256()))
        identity = TlsIdentity(self.folder / f"{common_name}.pem", self.folder / f"{common_name}.key")
        write_secret(identity.private_key, _pem_key(key))
        identity.certificate.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return identity
