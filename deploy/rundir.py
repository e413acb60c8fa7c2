"""The run folder tells whoever wants to join a run how: ``<run folder>/connection.json``.

Every ``mtlplan run`` writes, before it starts any child, ``connection.json``
(mode 0600: it holds the run's credential) into its run folder::

    {"run": "run-20261216-153000-4242",          # the key prefix's run name
     "endpoint": "tcp/127.0.0.1:40123",          # the run's zenoh router
     "config": {...},                            # a complete zenoh CLIENT config, credential included
     "secure": true}                             # false for `mtlplan run --open`

``inject``, the browser view and hand-started processes (``--run-dir DIR``)
read it with :func:`read_run_info` and open their session with
:meth:`RunInfo.zenoh_config`; :func:`newest_run_dir` finds the run started
last from the current folder (under ``runs/``).

**The credential.**  By default a run is secured on its machine: the launcher
makes a fresh user name and a 144-bit random password for the run, writes the
router's ``user:password`` dictionary as ``zenoh-users.txt`` (0600) next to
``connection.json``, and its router (listening on 127.0.0.1 only) admits only
sessions that prove they hold the password (zenoh's user/password
authentication: a challenge, the password itself never travels).  A local
process without read access to the run folder can neither publish nor read
anything of the run.  ``--open`` keeps the router open to every local process
(``secure`` false, no credential in the config).
"""
from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from spec.errors import MtlplanError
from spec.keys import name_problem

CONNECTION_FILE = "connection.json"
USERS_FILE = "zenoh-users.txt"
RUN_USER = "mtlplan-run"
#: every joining client's lease (s/1000): a killed process' tokens go within 1 s, as in the default config
LEASE_MS = 1000
#: a large team loads the machine and the router: leases grow by this much per agent, up to LEASE_MAX_MS,
#: so that a process starved of CPU for a moment does not lose its tokens (false membership events)
LEASE_PER_AGENT_MS = 100
LEASE_MAX_MS = 10_000


def lease_for_team(n_agents: int) -> int:
    """The lease (ms) of a run with ``n_agents``: 1 s up to 10 agents, then 0.1 s per agent, at most 10 s."""
    return int(min(LEASE_MAX_MS, max(LEASE_MS, LEASE_PER_AGENT_MS * n_agents)))
#: per connection attempt of a client (the transport retries and says so; see spec.transport.open_session)
CONNECT_ATTEMPT_MS = 1000
DEFAULT_BASE = Path("runs")


@dataclass(frozen=True)
class RunInfo:
    """What ``connection.json`` holds, and the folder it was read from."""

    run: str
    endpoint: str
    config: dict[str, Any]
    secure: bool
    folder: Path

    def zenoh_config(self) -> zenoh.Config:
        """The client configuration as a ``zenoh.Config`` (a fresh one per call: zenoh consumes it)."""
        try:
            return zenoh.Config.from_json5(json.dumps(self.config))
        except zenoh.ZError as exc:
            raise MtlplanError(f"{self.folder / CONNECTION_FILE}: the zenoh config is not valid: {exc}") from None


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` readable by its owner only (mode 0600), replacing any old file atomically."""
    scratch = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    scratch.unlink(missing_ok=True)
    fd = os.open(scratch, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as out:
        out.write(text)
    os.replace(scratch, path)


def write_run_info(folder: Path, info: RunInfo) -> Path:
    """Write ``folder/connection.json`` (mode 0600); returns its path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CONNECTION_FILE
    body = {"run": info.run, "endpoint": info.endpoint, "config": info.config, "secure": info.secure}
    _write_private(path, json.dumps(body, indent=1) + "\n")
    return path


def read_run_info(folder: Path) -> RunInfo:
    """``folder/connection.json`` as a :class:`RunInfo`; one clear :class:`MtlplanError` if missing or bad."""
    path = Path(folder) / CONNECTION_FILE
    if not Path(folder).is_dir():
        raise MtlplanError(f"run folder {folder} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MtlplanError(f"{path} does not exist: is {folder} the folder of an `mtlplan run`?") from None
    except PermissionError:
        raise MtlplanError(f"{path}: not readable by this user (the run's credential is its owner's)") from None
    except (OSError, ValueError) as exc:
        raise MtlplanError(f"{path}: cannot be read as JSON ({exc})") from None
    where = str(path)
    if not isinstance(data, dict):
        raise MtlplanError(f"{where}: expected a JSON object")
    for key, kind in (("run", str), ("endpoint", str), ("config", dict), ("secure", bool)):
        if not isinstance(data.get(key), kind):
            raise MtlplanError(f"{where}: {key!r} is missing or not a {kind.__name__}")
    problem = name_problem("run name", data["run"])
    if problem is not None:
        raise MtlplanError(f"{where}: {problem}")
    return RunInfo(data["run"], data["endpoint"], data["config"], data["secure"], Path(folder))


def newest_run_dir(base: Path = DEFAULT_BASE) -> Path:
    """The run folder under ``base`` whose ``connection.json`` was written last (the run started last)."""
    candidates = []
    if Path(base).is_dir():
        for entry in Path(base).iterdir():
            try:
                candidates.append(((entry / CONNECTION_FILE).stat().st_mtime, entry))
            except OSError:
                continue
    if not candidates:
        raise MtlplanError(f"no run started from this folder: {base}/*/{CONNECTION_FILE} does not exist "
                           "(start one with `mtlplan run`, or give --run-dir DIR)")
    return max(candidates)[1]


def client_config(endpoint: str, password: str | None, lease_ms: int = LEASE_MS) -> dict[str, Any]:
    """A zenoh client config for a session on the run's router (user/password auth unless ``password`` is None).

    Zenoh's shared memory is off: the messages are small, and its 16 MiB segment, touched in every
    process, was a fifth of an agent's resident memory.
    """
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": CONNECT_ATTEMPT_MS},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": {"enabled": False}},
    }
    if password is not None:
        config["transport"]["auth"] = {"usrpwd": {"user": RUN_USER, "password": password}}
    return config


def router_config(endpoint: str, users_file: Path | None, lease_ms: int = LEASE_MS) -> dict[str, Any]:
    """The launcher's router: listens on ``endpoint`` only; with ``users_file`` it admits only its users."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": {"enabled": False}},
    }
    if users_file is not None:
        config["transport"]["auth"] = {"usrpwd": {"dictionary_file": str(users_file)}}
    return config


def prepare_run(folder: Path, run: str, endpoint: str, secure: bool,
                lease_ms: int = LEASE_MS) -> tuple[RunInfo, zenoh.Config]:
    """Write the run's credential (if ``secure``) and ``connection.json``; returns them and the router config."""
    folder.mkdir(parents=True, exist_ok=True)
    users = None
    password = None
    if secure:
        password = secrets.token_urlsafe(18)  # 144 random bits, never contains ':'
        users = (folder / USERS_FILE).resolve()
        _write_private(users, f"{RUN_USER}:{password}\n")
    info = RunInfo(run, endpoint, client_config(endpoint, password, lease_ms), secure, folder)
    write_run_info(folder, info)
    router = zenoh.Config.from_json5(json.dumps(router_config(endpoint, users, lease_ms)))
    return info, router
