"""Credentials and zenoh configurations that keep strangers out of an mtlplan run.

Two independent locks, both checked by the zenoh router before any message
flows:

* **mutual TLS** -- the router shows a certificate signed by the run's CA (so
  robots do not join an impostor) and demands one from every client (so only
  hosts holding a key the CA signed get in); every link is encrypted;
* **user/password** -- each host also presents its own user name and password,
  which the router looks up in a dictionary file (``user:password`` lines).

Certificates are made with the ``openssl`` command-line tool (EC P-256 keys,
SHA-256 signatures); private keys are written with mode 0600 and never
printed.  Configuration files are JSON (valid JSON5) that ``--config`` of every
mtlplan process accepts.
"""
from __future__ import annotations

import ipaddress
import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spec.errors import MtlplanError

DEFAULT_PORT = 7447
DEFAULT_DAYS = 365
LEASE_MS = 1000  # same 1 s failure detection as the runtime's default (membership, issue 6)
_HOST = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9.-]{0,62})$")


class SecurityError(MtlplanError):
    """Certificates or credentials that cannot be made or do not fit together."""


@dataclass(frozen=True)
class Credential:
    """A PEM certificate and the PEM private key that goes with it."""

    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class Fleet:
    """What :func:`create_fleet` wrote: the CA, the router's folder and one folder per host."""

    directory: Path
    ca: Credential
    router_dir: Path
    host_dirs: dict[str, Path]
    router_issued: bool  # False when an existing router certificate and config were kept


# ---------------------------------------------------------------------------
# certificates (openssl CLI)


def _openssl() -> str:
    path = shutil.which("openssl")
    if path is None:
        raise SecurityError("the 'openssl' command is not on PATH; install it (e.g. apt-get install openssl) "
                            "to generate certificates")
    return path


def _run_openssl(args: Sequence[str], stdin: bytes | None = None) -> bytes:
    done = subprocess.run([_openssl(), *args], input=stdin, capture_output=True, check=False)
    if done.returncode != 0:
        problem = done.stderr.decode(errors="replace").strip().splitlines()
        raise SecurityError(f"openssl {args[0]} failed: {problem[-1] if problem else 'no message'}")
    return done.stdout


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by its owner only (mode 0600), replacing any old file."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def _new_key(path: Path) -> None:
    _write_private(path, _run_openssl(["genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256"]))


def check_host(name: str) -> str:
    """Return ``name`` if it can be a host name, certificate name, user name and folder name at once."""
    if not isinstance(name, str) or not _HOST.match(name) or ".." in name:
        raise SecurityError(f"host name {name!r} is not valid: use 1-63 letters, digits, '.' or '-', "
                            "starting with a letter or digit")
    return name


def _subject_alt_names(hosts: Iterable[str]) -> str:
    """``DNS:name`` or ``IP:addr`` entries for the certificate's subjectAltName."""
    entries = []
    for host in hosts:
        try:
            entries.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            entries.append(f"DNS:{check_host(host)}")
    return ",".join(dict.fromkeys(entries))


def create_ca(directory: Path, name: str = "mtlplan run CA", days: int = DEFAULT_DAYS) -> Credential:
    """A self-signed CA (``ca.pem``, ``ca-key.pem``) in ``directory``; it signs every other certificate."""
    if days < 1:
        raise SecurityError(f"certificate validity must be at least 1 day, got {days}")
    directory.mkdir(parents=True, exist_ok=True)
    ca = Credential(directory / "ca.pem", directory / "ca-key.pem")
    _new_key(ca.private_key)
    _run_openssl(["req", "-x509", "-new", "-key", str(ca.private_key), "-sha256", "-days", str(days),
                  "-subj", f"/CN={name}", "-out", str(ca.certificate),
                  "-addext", "basicConstraints=critical,CA:TRUE,pathlen:0",
                  "-addext", "keyUsage=critical,keyCertSign,cRLSign"])
    return ca


def issue_certificate(ca: Credential, directory: Path, name: str, hosts: Sequence[str] = (),
                      days: int = DEFAULT_DAYS) -> Credential:
    """``cert.pem`` + ``key.pem`` in ``directory`` for ``name``, signed by ``ca``.

    The certificate serves both ends of a TLS link (extended key usage
    serverAuth and clientAuth); ``hosts`` (names or IP addresses, plus ``name``
    itself) go into subjectAltName, which a client checks against the address it
    dialled.
    """
    if days < 1:
        raise SecurityError(f"certificate validity must be at least 1 day, got {days}")
    check_host(name)
    directory.mkdir(parents=True, exist_ok=True)
    leaf = Credential(directory / "cert.pem", directory / "key.pem")
    _new_key(leaf.private_key)
    request = _run_openssl(["req", "-new", "-key", str(leaf.private_key), "-subj", f"/CN={name}"])
    extensions = "\n".join([
        "basicConstraints=critical,CA:FALSE",
        "keyUsage=critical,digitalSignature",
        "extendedKeyUsage=serverAuth,clientAuth",
        f"subjectAltName={_subject_alt_names([name, *hosts])}",
    ])
    with tempfile.TemporaryDirectory() as scratch:
        ext_file = Path(scratch) / "ext.cnf"
        ext_file.write_text(extensions + "\n")
        _run_openssl(["x509", "-req", "-CA", str(ca.certificate), "-CAkey", str(ca.private_key),
                      "-set_serial", f"0x{secrets.token_hex(16)}", "-days", str(days), "-sha256",
                      "-extfile", str(ext_file), "-out", str(leaf.certificate)], stdin=request)
    return leaf


# ---------------------------------------------------------------------------
# zenoh configurations


def _require_tls(endpoints: Sequence[str], what: str) -> list[str]:
    if not endpoints:
        raise SecurityError(f"a secured {what} needs at least one tls/HOST:PORT endpoint")
    for endpoint in endpoints:
        if not endpoint.startswith("tls/"):
            raise SecurityError(f"{what} endpoint {endpoint!r} is not a TLS endpoint; "
                                "a secured fleet only uses tls/HOST:PORT")
    return list(endpoints)


def router_config(ca_certificate: str, certificate: str, private_key: str, listen: Sequence[str],
                  dictionary_file: str) -> dict[str, Any]:
    """zenoh router settings: TLS only, client certificates required, passwords from ``dictionary_file``."""
    return {
        "mode": "router",
        "listen": {"endpoints": _require_tls(listen, "router listen")},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tx": {"lease": LEASE_MS},
                "tls": {
                    "root_ca_certificate": ca_certificate,
                    "listen_certificate": certificate,
                    "listen_private_key": private_key,
                    "enable_mtls": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": dictionary_file}},
        },
    }


def client_config(ca_certificate: str, certificate: str, private_key: str, connect: Sequence[str],
                  user: str, password: str) -> dict[str, Any]:
    """zenoh client settings: TLS only, the router's name checked, own certificate and password shown."""
    if ":" in user or not password:
        raise SecurityError(f"user {user!r}: user names cannot contain ':' and the password cannot be empty")
    return {
        "mode": "client",
        "connect": {"endpoints": _require_tls(connect, "client connect")},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tx": {"lease": LEASE_MS},
                "tls": {
                    "root_ca_certificate": ca_certificate,
                    "connect_certificate": certificate,
                    "connect_private_key": private_key,
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                },
            },
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def write_config(config: Mapping[str, Any], path: Path, comment: str) -> Path:
    """Write ``config`` as a JSON5 file (a ``//`` comment, then JSON), mode 0600: it may hold a password."""
    lines = [f"// {line}" for line in comment.splitlines()]
    _write_private(path, ("\n".join(lines) + "\n" + json.dumps(config, indent=2) + "\n").encode())
    return path


def read_dictionary(path: Path) -> dict[str, str]:
    """``user:password`` lines of a zenoh dictionary file (missing file: empty)."""
    if not path.is_file():
        return {}
    entries = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise SecurityError(f"{path}:{number}: expected 'user:password'")
        entries[user] = password
    return entries


def write_dictionary(path: Path, entries: Mapping[str, str]) -> Path:
    """The router's ``user:password`` file, mode 0600."""
    _write_private(path, "".join(f"{user}:{password}\n" for user, password in sorted(entries.items())).encode())
    return path


def new_password() -> str:
    """144 random bits, URL-safe base64 (never contains ':')."""
    return secrets.token_urlsafe(18)


# ---------------------------------------------------------------------------
# a whole fleet


def _check_router_address(host: str) -> str:
    """A router name or IPv4 address; zenoh 1.x TLS cannot check an IPv6 literal against a certificate."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return check_host(host)
    if address.version == 6:
        raise SecurityError(f"router address {host!r}: zenoh's TLS cannot verify a router dialled by an IPv6 "
                            "literal; give a host name for it (DNS or /etc/hosts) instead")
    return str(address)


def create_fleet(directory: Path, hosts: Sequence[str], routers: Sequence[str] = ("localhost",),
                 port: int = DEFAULT_PORT, days: int = DEFAULT_DAYS, install_dir: str | None = None,
                 force: bool = False) -> Fleet:
    """CA, router and per-host credentials plus ready zenoh configs under ``directory``.

    Layout: ``ca/`` (CA key: keep it on the admin machine), ``router/`` and
    ``hosts/<host>/``, each holding ``ca.pem``, ``cert.pem``, ``key.pem`` and
    ``zenoh.json5`` (the router's also ``users.txt``).  Config paths point at the
    folder itself, or at ``install_dir`` when the folder will be copied there on
    its machine.  An existing CA is reused, so hosts can be added later; an
    existing host or router folder is replaced only with ``force``.
    """
    if not hosts:
        raise SecurityError("give at least one host to issue a client certificate for")
    if not routers:
        raise SecurityError("give at least one name or address of the router")
    if not 0 < port < 65536:
        raise SecurityError(f"port {port} is not in 1..65535")
    for host in hosts:
        check_host(host)
    for router in routers:
        _check_router_address(router)
    duplicates = sorted({h for h in hosts if list(hosts).count(h) > 1})
    if duplicates:
        raise SecurityError(f"host {duplicates[0]!r} is given more than once")
    if "router" in hosts:
        raise SecurityError("'router' is reserved for the router's own folder; name the host differently")

    directory = directory.resolve()
    ca_dir, router_dir = directory / "ca", directory / "router"
    host_dirs = {host: directory / "hosts" / host for host in hosts}
    if not force:
        taken = [str(d) for d in host_dirs.values() if d.exists()]
        if taken:
            raise SecurityError(f"{taken[0]} already exists; pass --force to issue a new certificate "
                                "and password for that host")

    ca = Credential(ca_dir / "ca.pem", ca_dir / "ca-key.pem")
    if ca.certificate.exists() != ca.private_key.exists():
        raise SecurityError(f"{ca_dir} holds only one of ca.pem and ca-key.pem; restore the other or remove both")
    if not ca.certificate.exists():
        create_ca(ca_dir, days=days)

    def placed(folder: Path, name: str) -> str:
        return str(Path(install_dir) / name) if install_dir else str(folder / name)

    dictionary = router_dir / "users.txt"
    passwords = {host: new_password() for host in hosts}
    router_issued = force or not (router_dir / "cert.pem").exists()
    if router_issued:
        issue_certificate(ca, router_dir, "router", [*routers, "localhost", "127.0.0.1"], days)
        shutil.copyfile(ca.certificate, router_dir / "ca.pem")
        write_config(
            router_config(placed(router_dir, "ca.pem"), placed(router_dir, "cert.pem"),
                          placed(router_dir, "key.pem"), [f"tls/[::]:{port}"], placed(router_dir, "users.txt")),
            router_dir / "zenoh.json5",
            "mtlplan router: mutual TLS + user/password (written by `mtlplan certs`).\n"
            "Start it with: mtlplan router --config zenoh.json5",
        )
    write_dictionary(dictionary, {**read_dictionary(dictionary), **passwords})

    for host, folder in host_dirs.items():
        issue_certificate(ca, folder, host, days=days)
        shutil.copyfile(ca.certificate, folder / "ca.pem")
        write_config(
            client_config(placed(folder, "ca.pem"), placed(folder, "cert.pem"), placed(folder, "key.pem"),
                          [f"tls/{routers[0]}:{port}"], host, passwords[host]),
            folder / "zenoh.json5",
            f"mtlplan host {host}: client of the router over mutual TLS + user/password "
            "(written by `mtlplan certs`).\nUse it with: mtlplan agent|hub|env ... --config zenoh.json5",
        )
    return Fleet(directory, ca, router_dir, host_dirs, router_issued)
