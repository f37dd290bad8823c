"""The station's TLS certificate: the operator's own, or one the station makes for itself.

A station that serves beyond loopback speaks TLS only (``gcs.server.front``). Its
certificate is, in order:

- the operator's: ``tls_cert_file`` and ``tls_key_file`` (PEM; the chain in the cert
  file, leaf first), e.g. one issued by the team's own CA, which observers' machines
  trust already;
- else a self-signed one, made at the first start that needs it and kept in
  ``<state_dir>/tls/`` (``station.crt``, ``station.key`` readable by its owner only), so
  that its fingerprint stays the same from one start to the next and an observer checks
  it once. It is made again (and the new fingerprint said) when it is within
  ``RENEW_BEFORE_S`` of expiring or does not name an address the station now serves.

An observer trusts a self-signed certificate by comparing its SHA-256 fingerprint (the
one a browser's certificate viewer shows) with the one the station printed at start
and that the operator handed out with the observer's token. A page served by the
station cannot vouch for it (a man in the middle would show his own), so the check is
out of band by design.

The key is ECDSA P-256 (fast handshakes on a small laptop); the certificate names
``localhost``, this machine's host name (and ``<name>.local``, its mDNS name), the
loopback addresses and each address the station binds, and this machine's addresses
when it binds every interface.
"""

from __future__ import annotations

import base64
import datetime
import hashlib
import ipaddress
import logging
import os
import socket
import ssl
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

VALID_DAYS = 730
"""A self-signed certificate's life: two seasons of flight tests."""
RENEW_BEFORE_S = 14 * 86400.0
"""A self-signed certificate this close to its end is made anew at start."""
CERT_NAME, KEY_NAME = "station.crt", "station.key"


class TlsError(ValueError):
    """A certificate or key that cannot be used (one clear line)."""


@dataclass(frozen=True)
class TlsIdentity:
    """The certificate the station serves: where it is, its fingerprints, whence it came.

    ``fingerprint``: SHA-256 of the certificate (DER), as browsers show it
    (``AB:CD:...``); ``spki_sha256``: base64 SHA-256 of its public key, the pin a client
    can be given (Chromium's ``--ignore-certificate-errors-spki-list``, HPKP-style);
    ``source``: ``"operator"`` (the settings' files), ``"self-signed"`` (reused) or
    ``"self-signed, new"`` (made at this start)."""

    cert_path: Path
    key_path: Path
    fingerprint: str
    spki_sha256: str
    source: str
    names: tuple[str, ...]

    def context(self) -> ssl.SSLContext:
        """A server-side context for this certificate (TLS 1.2 or later)."""
        return server_context(self.cert_path, self.key_path)

    def describe(self) -> str:
        what = {"operator": "the operator's certificate",
                "self-signed": "self-signed certificate (kept from an earlier start)",
                "self-signed, new": "self-signed certificate, made at this start"}[self.source]
        return f"{what} {self.cert_path}; SHA-256 fingerprint {self.fingerprint}"


def server_context(cert_path: Path, key_path: Path) -> ssl.SSLContext:
    """A server ``SSLContext`` over a PEM certificate (chain) and key; TlsError with the
    reason when they cannot be loaded or do not belong together."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(str(cert_path), str(key_path))
    except FileNotFoundError as exc:
        raise TlsError(f"no such file: {exc.filename}") from None
    except (ssl.SSLError, OSError) as exc:
        raise TlsError(f"cannot use the certificate {cert_path} with the key {key_path}: "
                       f"{exc}") from None
    return context


def fingerprint_text(der: bytes) -> str:
    """SHA-256 of a certificate as browsers show it: 32 colon-separated hex pairs."""
    return ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())


def _load_pem_cert(path: Path):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except FileNotFoundError:
        raise TlsError(f"no such certificate file: {path}") from None
    except (OSError, ValueError) as exc:
        raise TlsError(f"{path} is not a PEM certificate: {exc}") from None


def identity_of(cert_path: Path, key_path: Path, source: str) -> TlsIdentity:
    """The identity of a certificate on disk (checked: it loads with its key)."""
    from cryptography.hazmat.primitives import serialization

    server_context(cert_path, key_path)
    cert = _load_pem_cert(cert_path)
    der = cert.public_bytes(serialization.Encoding.DER)
    spki = cert.public_key().public_bytes(serialization.Encoding.DER,
                                          serialization.PublicFormat.SubjectPublicKeyInfo)
    return TlsIdentity(cert_path, key_path, fingerprint_text(der),
                       base64.b64encode(hashlib.sha256(spki).digest()).decode(), source,
                       tuple(_names_of(cert)))


def _names_of(cert) -> list[str]:
    from cryptography import x509

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return ([str(n).lower() for n in san.get_values_for_type(x509.DNSName)]
            + [str(a) for a in san.get_values_for_type(x509.IPAddress)])


def wanted_names(bind_hosts: Iterable[str]) -> list[str]:
    """What a self-signed certificate names for servers bound to ``bind_hosts``."""
    host = socket.gethostname().lower()
    names = ["localhost", host, f"{host}.local", "127.0.0.1", "::1"]
    for bind in bind_hosts:
        bind = bind.strip().strip("[]").lower()
        if bind in ("0.0.0.0", "::", ""):  # every interface: the addresses it has
            try:
                infos = socket.getaddrinfo(host, None)
            except OSError:
                infos = []
            names += [info[4][0] for info in infos]
        else:
            names.append(bind)
    out: list[str] = []
    for name in names:
        try:
            name = str(ipaddress.ip_address(name.split("%")[0]))
        except ValueError:
            pass
        if name and name not in out:
            out.append(name)
    return out


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by its owner only, from the first byte."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    os.replace(tmp, path)


def make_self_signed(folder: Path, names: Iterable[str],
                     valid_days: int = VALID_DAYS) -> TlsIdentity:
    """A new ECDSA P-256 key and a self-signed certificate for ``names`` in ``folder``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    names = list(names)
    alt: list[x509.GeneralName] = []
    for name in names:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            alt.append(x509.DNSName(name))
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                            f"gcs station {socket.gethostname()}"[:64]),
                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "gcs ground station")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=valid_days))
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]),
                           critical=False)
            .sign(key, hashes.SHA256()))
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    key_path, cert_path = folder / KEY_NAME, folder / CERT_NAME
    _write_private(key_path, key.private_bytes(serialization.Encoding.PEM,
                                               serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()))
    _write_private(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    os.chmod(cert_path, 0o644)  # public: observers may be handed it
    return identity_of(cert_path, key_path, "self-signed, new")


def station_identity(state_dir: Path, bind_hosts: Iterable[str], cert_file: str = "",
                     key_file: str = "") -> TlsIdentity:
    """The certificate to serve (module docstring): the operator's files when given,
    else the self-signed one in ``state_dir/tls``, made or made anew when needed."""
    if cert_file or key_file:
        if not (cert_file and key_file):
            raise TlsError("give both tls_cert_file and tls_key_file (or neither: the "
                           "station then makes a self-signed certificate)")
        return identity_of(Path(cert_file).expanduser(), Path(key_file).expanduser(),
                           "operator")
    folder = Path(state_dir).expanduser() / "tls"
    names = wanted_names(bind_hosts)
    cert_path, key_path = folder / CERT_NAME, folder / KEY_NAME
    if cert_path.is_file() and key_path.is_file():
        try:
            identity = identity_of(cert_path, key_path, "self-signed")
            cert = _load_pem_cert(cert_path)
            left_s = (cert.not_valid_after_utc
                      - datetime.datetime.now(datetime.UTC)).total_seconds()
            missing = [n for n in names if n not in identity.names]
            if left_s > RENEW_BEFORE_S and not missing:
                return identity
            why = (f"it ends in {left_s / 86400:.0f} days" if left_s <= RENEW_BEFORE_S
                   else f"it does not name {', '.join(missing)}")
            log.warning("making a new self-signed certificate: %s", why)
            names = list(dict.fromkeys([*identity.names, *names]))
        except TlsError as exc:
            log.warning("making a new self-signed certificate: the old one is unusable (%s)",
                        exc)
    return make_self_signed(folder, names)
