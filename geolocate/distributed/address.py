"""Which schedulers a client may talk to, and with what credentials.

Supported: ``local:N`` (an in-process LocalCluster on loopback with temporary TLS
credentials), ``cluster`` (the one `geolocate cluster start` runs, TLS with the credentials
in its folder), ``tls://HOST:PORT`` (credentials from Dask's own configuration, e.g.
``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``), and ``tcp://HOST:PORT`` on loopback. A plain
``tcp://`` scheduler on another host is refused unless the user says ``--insecure``: whoever
reaches its port can send its workers code to run, and tasks cross the network unencrypted.
Any other scheme (``http://``, ``inproc://``, ``ucx://``) is refused at once.
"""

import ipaddress
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from geolocate.distributed.record import DamagedRecord, read_record, tls_dir
from geolocate.errors import ConfigError

if TYPE_CHECKING:
    from distributed.security import Security

SUPPORTED = "local:N, cluster, tls://HOST:PORT or tcp://HOST:PORT"
SCHEMES = ("tcp", "tls")


def parse_scheduler(spec: str) -> tuple[str, int | str]:
    """('local', N) | ('address', 'tls://...' or 'tcp://...') | ('cluster', '')."""
    if spec.startswith("local:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"--scheduler {spec!r}: expected local:N with N >= 1 workers")
        return "local", n
    if spec == "cluster":
        return "cluster", ""
    if "://" in spec:
        scheme = spec.split("://", 1)[0].lower()
        if scheme not in SCHEMES:
            raise ConfigError(
                f"--scheduler {spec!r}: the {scheme}:// scheme is not supported; use {SUPPORTED}"
            )
        if not _host_port(spec):
            raise ConfigError(f"--scheduler {spec!r}: expected {scheme}://HOST:PORT")
        return "address", spec
    if ":" in spec and _host_port(f"tcp://{spec}"):
        return "address", f"tcp://{spec}"
    raise ConfigError(f"--scheduler {spec!r}: expected {SUPPORTED}")


def _host_port(address: str) -> tuple[str, int] | None:
    try:
        parts = urlsplit(address)
        port = parts.port
    except ValueError:
        return None
    return (parts.hostname, port) if parts.hostname and port else None


def is_loopback(address: str) -> bool:
    found = _host_port(address)
    if found is None:
        return False
    host = found[0]
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve anywhere


def plain_remote(address: str) -> bool:
    """An unencrypted, unauthenticated scheduler beyond this machine."""
    return address.lower().startswith("tcp://") and not is_loopback(address)


def insecure_warning(address: str) -> str:
    return (
        f"warning: --insecure: the Dask scheduler at {address} is reached over plain TCP: "
        "anyone who reaches its or its workers' ports can run code as their user and read "
        "the tasks; use tls:// (README: the cluster's security model)"
    )


def client_security(address: str, data_dir: Path, insecure: bool) -> "Security | None":
    """The credentials to reach ``address`` (None: plain TCP, allowed on loopback or with
    ``insecure``); ConfigError when the address is not allowed or has no credentials."""
    if plain_remote(address):
        if not insecure:
            raise ConfigError(
                f"--scheduler {address}: refusing plain TCP to another host (anyone who "
                "reaches it can run code on its workers): use tls:// with certificates "
                "(`geolocate cluster certs`), or --insecure on a network you trust"
            )
        return None
    if not address.lower().startswith("tls://"):
        return None
    from geolocate.distributed import tls

    try:
        record = read_record(data_dir)
    except DamagedRecord:
        record = None
    if record is not None and record.address == address:
        return tls.client_security(tls_dir(data_dir))
    import dask.config
    from distributed.security import Security

    if not dask.config.get("distributed.comm.tls.ca-file", None):
        raise ConfigError(
            f"--scheduler {address}: no TLS credentials for it: set "
            "DASK_DISTRIBUTED__COMM__TLS__CA_FILE, DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT "
            "and DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY to the files of "
            "`geolocate cluster certs DIR` (ca.pem, client.pem, client.key)"
        )
    return Security(require_encryption=True)  # type: ignore[no-untyped-call]
