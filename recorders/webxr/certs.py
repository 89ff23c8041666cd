"""TLS for the WebXR page: WebXR needs a secure context, so the page and its socket use HTTPS/WSS.

Either the user's own certificate and key (``--cert/--key``), or a self-signed pair made on the
first run in a per-user folder and reused after that (so the headset's browser accepts it once).
The self-signed certificate names localhost, 127.0.0.1, ::1 and, when serving the LAN, this
machine's LAN addresses and host name; it is made again when a needed name is missing or it is
about to expire (the browser then asks again).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

from recorders.webxr.config import is_loopback

CERT_NAME = "cert.pem"
KEY_NAME = "key.pem"
VALID_DAYS = 365
RENEW_DAYS = 14


class CertificateError(ValueError):
    """The certificate or key cannot be made or loaded; the message says what to do."""


def default_cert_dir() -> Path:
    """``$XDG_CONFIG_HOME/g1-teleop/webxr`` (``~/.config/g1-teleop/webxr`` by default)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "g1-teleop" / "webxr"


def lan_addresses() -> list[str]:
    """This machine's non-loopback IPv4 addresses, the default route's first.

    The route lookup ``connect``s a UDP socket to a documentation address (RFC 5737): the kernel
    picks the outgoing interface; no packet is sent.
    """
    out: list[str] = []
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))
            out.append(s.getsockname()[0])
    except OSError:
        pass
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            out.append(str(info[4][0]))
    except OSError:
        pass
    seen: list[str] = []
    for a in out:
        try:
            ip = ipaddress.ip_address(a)
        except ValueError:
            continue
        if not (ip.is_loopback or ip.is_unspecified or ip.is_link_local) and a not in seen:
            seen.append(a)
    return seen


def certificate_names(host: str, lan: bool) -> tuple[list[str], list[str]]:
    """(DNS names, IP addresses) a certificate for ``host`` must name."""
    dns = ["localhost"]
    ips = ["127.0.0.1", "::1"]
    if lan:
        name = socket.gethostname()
        if name and name not in dns:
            dns.append(name)
        for a in lan_addresses():
            if a not in ips:
                ips.append(a)
    try:
        ip = ipaddress.ip_address(host)
        if not ip.is_unspecified and str(ip) not in ips:
            ips.append(str(ip))
    except ValueError:
        if host not in dns:
            dns.append(host)
    return dns, ips


@dataclass(frozen=True)
class CertificateInfo:
    """The certificate in use: files, whether this run made it, its SHA-256 fingerprint."""

    cert: Path
    key: Path
    created: bool
    self_signed: bool
    fingerprint: str
    names: tuple[str, ...]


def _load_x509(path: Path):
    from cryptography import x509

    return x509.load_pem_x509_certificate(path.read_bytes())


def _fingerprint(cert) -> str:
    from cryptography.hazmat.primitives import hashes

    return cert.fingerprint(hashes.SHA256()).hex(":").upper()


def _names_of(cert) -> tuple[set[str], set[str]]:
    from cryptography import x509

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return set(), set()
    return (
        set(san.get_values_for_type(x509.DNSName)),
        {str(a) for a in san.get_values_for_type(x509.IPAddress)},
    )


def _still_good(cert_path: Path, key_path: Path, dns: list[str], ips: list[str]) -> bool:
    if not (cert_path.is_file() and key_path.is_file()):
        return False
    try:
        cert = _load_x509(cert_path)
    except (ValueError, OSError):
        return False
    have_dns, have_ips = _names_of(cert)
    renew_at = dt.datetime.now(dt.UTC) + dt.timedelta(days=RENEW_DAYS)
    return set(dns) <= have_dns and set(ips) <= have_ips and cert.not_valid_after_utc > renew_at


def make_self_signed(cert_path: Path, key_path: Path, dns: list[str], ips: list[str]) -> None:
    """Write a new self-signed EC P-256 certificate naming ``dns`` and ``ips`` (PEM; the key
    readable by the user only)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, "g1-teleop WebXR (self-signed)"),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "g1-teleop"),
        ]
    )
    now = dt.datetime.now(dt.UTC)
    san = [x509.DNSName(d) for d in dns] + [x509.IPAddress(ipaddress.ip_address(a)) for a in ips]
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.chmod(cert_path.parent, 0o700)
    except OSError:
        pass
    key_bytes = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    tmp_key = key_path.with_name(key_path.name + ".tmp")
    fd = os.open(tmp_key, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key_bytes)
    tmp_cert = cert_path.with_name(cert_path.name + ".tmp")
    tmp_cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    os.replace(tmp_key, key_path)
    os.replace(tmp_cert, cert_path)


def ensure_certificate(
    host: str,
    cert: Path | None = None,
    key: Path | None = None,
    cert_dir: Path | None = None,
) -> CertificateInfo:
    """The certificate to serve ``host`` with: the user's ``cert``/``key`` if given (checked to
    exist), else the self-signed pair in ``cert_dir`` (made, or made again, as needed)."""
    if cert is not None and key is not None:
        for what, p in (("certificate", cert), ("key", key)):
            if not Path(p).is_file():
                raise CertificateError(
                    f"--{'cert' if what == 'certificate' else 'key'}: no {what} file at {p}; "
                    "give a PEM file, or leave both --cert and --key out for a self-signed one"
                )
        try:
            c = _load_x509(Path(cert))
        except (ValueError, OSError) as e:
            raise CertificateError(f"--cert: {cert} is not a PEM certificate ({e})") from e
        dns, ips = _names_of(c)
        return CertificateInfo(
            Path(cert), Path(key), False, c.issuer == c.subject, _fingerprint(c), (*dns, *ips)
        )
    folder = Path(cert_dir) if cert_dir is not None else default_cert_dir()
    cert_path, key_path = folder / CERT_NAME, folder / KEY_NAME
    dns, ips = certificate_names(host, lan=not is_loopback(host))
    created = False
    if not _still_good(cert_path, key_path, dns, ips):
        try:
            make_self_signed(cert_path, key_path, dns, ips)
        except OSError as e:
            raise CertificateError(
                f"cannot write the self-signed certificate to {folder} ({e}); pass --cert-dir "
                "with a writable folder, or your own --cert and --key"
            ) from e
        created = True
    c = _load_x509(cert_path)
    have_dns, have_ips = _names_of(c)
    return CertificateInfo(
        cert_path, key_path, created, True, _fingerprint(c), (*sorted(have_dns), *sorted(have_ips))
    )


def server_context(info: CertificateInfo) -> ssl.SSLContext:
    """A TLS ≥ 1.2 server context for ``info``'s certificate and key."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.set_alpn_protocols(["http/1.1"])
    try:
        ctx.load_cert_chain(str(info.cert), str(info.key))
    except (ssl.SSLError, OSError) as e:
        raise CertificateError(
            f"cannot load the certificate {info.cert} with the key {info.key} ({e}); check that "
            "the key belongs to the certificate and is not password-protected"
        ) from e
    return ctx
