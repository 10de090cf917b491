"""TLS credentials for a Dask cluster: a private CA and one certificate per role.

Dask's TLS is mutual: the scheduler, every worker and every client show a certificate the
cluster's CA signed, and refuse a peer that does not (dask checks the CA, not host names:
``check_hostname`` is off, so one certificate serves every host of a role). Whoever can read
a role's key file can join as that role, so keys are written 0600 in a 0700 folder.

Files in the folder (``geolocate cluster certs DIR``, or ``<data>/cluster/tls`` for the
cluster ``geolocate cluster start`` runs)::

    ca.pem                     the CA certificate (public: every process needs it)
    ca.key                     the CA's key (only to sign more certificates; 0600)
    scheduler.pem/.key         worker.pem/.key         client.pem/.key
"""

import datetime
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from geolocate.errors import ClusterError

if TYPE_CHECKING:
    from distributed.security import Security

ROLES = ("scheduler", "worker", "client")
DAYS = 3650  # a private CA of our own: a short life buys nothing but expiry outages


@dataclass(frozen=True)
class RoleFiles:
    ca: Path
    cert: Path
    key: Path


def role_files(folder: Path, role: str) -> RoleFiles:
    return RoleFiles(folder / "ca.pem", folder / f"{role}.pem", folder / f"{role}.key")


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write to a temporary name created with ``mode`` (never readable by others, even for a
    moment), then rename over ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
    os.replace(tmp, path)


def make_credentials(folder: Path, *, keep_ca_key: bool = True) -> dict[str, RoleFiles]:
    """A new CA and a certificate with its key for each role, written into ``folder``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=DAYS))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        folder.chmod(0o700)
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_usage = x509.KeyUsage(
            digital_signature=True, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
            encipher_only=False, decipher_only=False,
        )  # fmt: skip
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name("geolocate dask CA"))
            .issuer_name(name("geolocate dask CA"))
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(valid[0])
            .not_valid_after(valid[1])
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(ca_usage, critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        if keep_ca_key:
            _write(folder / "ca.key", pem_key(ca_key), 0o600)
        else:
            (folder / "ca.key").unlink(missing_ok=True)
        _write(folder / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), 0o644)
        out = {}
        for role in ROLES:
            key = ec.generate_private_key(ec.SECP256R1())
            cert = (
                x509.CertificateBuilder()
                .subject_name(name(f"geolocate dask {role}"))
                .issuer_name(ca_cert.subject)
                .public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(valid[0])
                .not_valid_after(valid[1])
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(
                    x509.ExtendedKeyUsage(
                        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                    ),
                    critical=False,
                )  # every role both listens and connects
                .sign(ca_key, hashes.SHA256())
            )
            files = role_files(folder, role)
            _write(files.key, pem_key(key), 0o600)
            _write(files.cert, cert.public_bytes(serialization.Encoding.PEM), 0o644)
            out[role] = files
    except OSError as exc:
        raise ClusterError(
            f"cannot write TLS credentials in {folder} ({exc.strerror}): give a folder this "
            "user can write"
        ) from None
    return out


def client_security(folder: Path) -> "Security":
    """Dask's Security of a client from the files in ``folder``; encryption required."""
    from distributed.security import Security

    role = "client"
    files = role_files(folder, role)
    missing = [p for p in (files.ca, files.cert, files.key) if not p.is_file()]
    if missing:
        raise ClusterError(
            f"no TLS credentials for the Dask {role} in {folder} (missing {missing[0].name}): "
            "`geolocate cluster stop` and `geolocate cluster start` again"
        )
    return Security(  # type: ignore[no-untyped-call]
        tls_ca_file=str(files.ca),
        tls_client_cert=str(files.cert),
        tls_client_key=str(files.key),
        require_encryption=True,
    )
