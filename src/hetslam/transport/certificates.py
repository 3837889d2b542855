"""The secrets of a secure topology: a private CA, one mutual-TLS certificate per role, and the
REST API's bearer token (docs/deploy.md, "Secure topology").

    <dir>/ca.pem  ca-key.pem  <role>.pem  <role>-key.pem  api-token

The role is the certificate's common name: the router's access control gives each common name its
rights (transport/roles.py), so whoever holds a role's key acts as that role. Made on first use and
reused afterwards (ensure_secrets), so restarting a topology keeps its identities; keys and the
token are mode 0600, the certificates 0644.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets as _random
from pathlib import Path

from hetslam.transport.errors import ServiceConfigError

ROLES = ("router", "tracker", "mapper", "worker", "api", "feeder", "viewer", "supervisor")  # supervisor: `hetslam up` itself
# the names clients dial the router by: its certificate must carry the one they use
DEFAULT_ROUTER_NAMES = ("localhost", "127.0.0.1")
TOKEN_FILE = "api-token"
ENV_SECRETS = "HETSLAM_SECRETS"
_DAYS = 825


def _need_cryptography():
    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise ServiceConfigError("making certificates needs the 'cryptography' package: pip install 'hetslam[services]'") from None


def _write(path: Path, data: bytes, mode: int) -> None:
    # created with its final mode: a key is never readable by others, not even for a moment
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hetslam"), x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _alt_names(names) -> list:
    from cryptography import x509

    out = []
    for n in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return out


def make_ca():
    """-> (key, certificate) of a new self-signed CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name("hetslam CA")).issuer_name(_name("hetslam CA"))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=3650))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
            .sign(key, hashes.SHA256()))  # fmt: skip
    return key, cert


def make_role_certificate(ca_key, ca_cert, role: str, router_names=DEFAULT_ROUTER_NAMES):
    """-> (key, certificate) for `role` (its common name), signed by the CA. The router's also
    serves TLS (serverAuth) under router_names; every other role only authenticates (clientAuth)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if role not in ROLES:
        raise ServiceConfigError(f"role {role!r} is not one of {', '.join(ROLES)}")
    key = _key()
    now = datetime.datetime.now(datetime.timezone.utc)
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if role == "router" else [])
    names = list(router_names) if role == "router" else [role]
    cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(True, False, False, False, False, False, False, False, False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(x509.SubjectAlternativeName(_alt_names(names)), critical=False)
            .sign(ca_key, hashes.SHA256()))  # fmt: skip
    return key, cert


def role_paths(secrets_dir: str | os.PathLike, role: str) -> tuple[Path, Path]:
    """-> (<dir>/<role>.pem, <dir>/<role>-key.pem), checked to exist."""
    d = Path(secrets_dir)
    cert, key = d / f"{role}.pem", d / f"{role}-key.pem"
    for p in (d / "ca.pem", cert, key):
        if not p.is_file():
            raise ServiceConfigError(f"secrets {d}: no {p.name} (make them with `hetslam secrets {d}` or `hetslam up --secure`)")
    return cert, key


def read_token(secrets_dir: str | os.PathLike) -> str:
    path = Path(secrets_dir) / TOKEN_FILE
    try:
        return path.read_text().strip()
    except OSError as exc:
        raise ServiceConfigError(f"secrets {secrets_dir}: cannot read the API token {path}: {exc}") from None


def ensure_secrets(secrets_dir: str | os.PathLike, router_names=DEFAULT_ROUTER_NAMES, roles=ROLES,
                   ca_dir: str | os.PathLike | None = None) -> list[Path]:  # fmt: skip
    """Make whatever of the CA, the role certificates and the API token is missing in secrets_dir
    (existing files are kept: a restart keeps the identities). -> the files written this time.

    ca_dir: where the CA's key is kept (default secrets_dir): a folder the services do not mount,
    so that a service's files cannot sign new certificates (compose.secure.yaml)."""
    _need_cryptography()
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    d = Path(secrets_dir)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    written: list[Path] = []
    ca_pem = d / "ca.pem"
    kd = Path(ca_dir) if ca_dir else d
    if ca_dir:
        kd.mkdir(parents=True, exist_ok=True)
        os.chmod(kd, 0o700)
    ca_key_pem = kd / "ca-key.pem"
    if ca_pem.is_file() != ca_key_pem.is_file():
        # a new CA would not have signed the certificates already there
        raise ServiceConfigError(f"secrets {d}: {ca_pem} and {ca_key_pem} must both exist or neither "
                                 "(remove the folder to start over)")  # fmt: skip
    if ca_pem.is_file():
        ca_cert = x509.load_pem_x509_certificate(ca_pem.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_pem.read_bytes(), password=None)
    else:
        ca_key, ca_cert = make_ca()
        _write(ca_key_pem, _key_pem(ca_key), 0o600)
        _write(ca_pem, ca_cert.public_bytes(serialization.Encoding.PEM), 0o644)
        written += [ca_pem, ca_key_pem]
    for role in roles:
        cert_path, key_path = d / f"{role}.pem", d / f"{role}-key.pem"
        if cert_path.is_file() and key_path.is_file():
            continue
        key, cert = make_role_certificate(ca_key, ca_cert, role, router_names)
        _write(key_path, _key_pem(key), 0o600)
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644)
        written += [cert_path, key_path]
    token = d / TOKEN_FILE
    if not token.is_file():
        _write(token, (_random.token_urlsafe(32) + "\n").encode(), 0o600)
        written.append(token)
    return written


def common_name(cert_path: str | os.PathLike) -> str:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
