"""The run folder tells whoever wants to join a run how: ``<run folder>/connection.json``.

Every ``mtlplan run`` writes, before it starts any child, ``connection.json``
(mode 0600: it holds the run's *user* credential) into its run folder::

    {"run": "run-20261216-153000-4242",          # the key prefix's run name
     "endpoint": "tcp/127.0.0.1:40123",          # the run's zenoh router
     "config": {...},                            # a complete zenoh CLIENT config, credential included
     "secure": true}                             # false for `mtlplan run --open`

``inject``, the browser view and ``mtlplan record --run-dir DIR`` read it with
:func:`read_run_info` and open their session with :meth:`RunInfo.zenoh_config`;
:func:`newest_run_dir` finds the run started last from the current folder
(under ``runs/``).  The run's own processes (env, hub, agents: the launcher's
children and hand-started ones, ``--run-dir DIR``) read ``process.json``
instead (same layout, mode 0600, :func:`read_process_info`): the *process*
credential.

**Two credentials, one lock.**  By default a run is secured on its machine:
the launcher makes a 144-bit random password for each of two zenoh users,
writes the router's ``user:password`` dictionary as ``zenoh-users.txt`` (0600)
next to them, and its router (listening on 127.0.0.1 only) admits only
sessions that prove they hold one of the passwords (zenoh's user/password
authentication: a challenge, the password itself never travels).  A local
process without read access to the run folder can neither publish nor read
anything of the run.  The router's access control (:func:`access_control`)
then tells the two users apart:

* ``mtlplan-process`` (``process.json``) may do everything under the run's prefix;
* ``mtlplan-user`` (``connection.json``) may *read* the run -- subscribe to
  any key of it, query its queryables (:data:`USER_QUERIES`), follow its
  liveliness tokens -- and *change* it only the way ``mtlplan inject`` does:
  put on ``env/cmd`` and query ``env/inject`` (:data:`USER_PUTS`).  Every
  other put, delete, queryable, reply or liveliness token of that user is
  refused by the router, before any process sees it: holding
  ``connection.json`` is not enough to forge a state, a plan, a control, a hub
  command, the regions or a liveliness token, nor to make the processes decode
  a flood of them (the hostile burst of ``mtlplan bench faults`` holds it).

The separation is between credentials, not between operating-system users:
both files belong to the user who started the run.  ``--open`` keeps the
router open to every local process (``secure`` false, no credential, no
access control).  A fleet over TLS (``mtlplan certs``, deploy/FLEET.md) keeps
one credential per host, every host a process.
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
from spec.keys import ROOT, VERSION_CHUNK, Keys, name_problem

CONNECTION_FILE = "connection.json"
PROCESS_FILE = "process.json"
USERS_FILE = "zenoh-users.txt"
#: the run's own processes (env, hub, agents): every right under the run's prefix
PROCESS_USER = "mtlplan-process"
#: the user's tools (inject, view, record): read the run, change it only through env/cmd and env/inject
TOOL_USER = "mtlplan-user"
#: the keys (after the run prefix) a tool may put on (``env/cmd``) or query with a payload that the env
#: acts on (``env/inject``)
USER_PUTS = ("env/cmd",)
#: the queryables a tool may ask (view, record and inject ask these; the env applies ``env/inject``)
USER_QUERIES = ("env/inject", "env/regions", "env/scenario", "env/state/*", "agent/*/plan", "hub/status",
                "stats/**")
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


def write_run_info(folder: Path, info: RunInfo, name: str = CONNECTION_FILE) -> Path:
    """Write ``folder/connection.json`` (or ``name``: :data:`PROCESS_FILE`), mode 0600; returns its path."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    body = {"run": info.run, "endpoint": info.endpoint, "config": info.config, "secure": info.secure}
    _write_private(path, json.dumps(body, indent=1) + "\n")
    return path


def read_run_info(folder: Path, name: str = CONNECTION_FILE) -> RunInfo:
    """``folder/connection.json`` (or ``name``) as a :class:`RunInfo`; one clear :class:`MtlplanError` if
    missing or bad."""
    path = Path(folder) / name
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


def read_process_info(folder: Path) -> RunInfo:
    """``folder/process.json``: how the run's own processes join it (the process credential)."""
    return read_run_info(folder, PROCESS_FILE)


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


def client_config(endpoint: str, password: str | None, lease_ms: int = LEASE_MS,
                  user: str = TOOL_USER) -> dict[str, Any]:
    """A zenoh client config for a session on the run's router (``user``/``password`` auth unless ``password``
    is None).

    Zenoh's shared memory is off: a stalled receiver may read a reused chunk, another message's bytes
    (:data:`spec.transport.SHARED_MEMORY_OFF`); and its 16 MiB segment, touched in every process, was a
    fifth of an agent's resident memory.
    """
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": CONNECT_ATTEMPT_MS},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": {"enabled": False}},
    }
    if password is not None:
        config["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
    return config


def access_control(run: str) -> dict[str, Any]:
    """The router's rules for run ``run``: whatever is not allowed here is refused (``default_permission``).

    ``ingress`` is what a session sends the router, ``egress`` what the router sends it.  Processes may do
    anything under the run's prefix; a tool may declare subscribers and query (:data:`USER_QUERIES`), follow
    liveliness tokens (of every run on the router: ``mtlplan record`` names the runs it sees when its own
    does not answer), put on :data:`USER_PUTS`, and receive everything of the run.
    """
    prefix = f"{ROOT}/{VERSION_CHUNK}/{run}"
    everything = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                  "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
    rules = [
        {"id": "process", "permission": "allow", "flows": ["ingress", "egress"], "messages": everything,
         "key_exprs": [f"{prefix}/**"]},
        {"id": "tool-read", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
         "key_exprs": [f"{prefix}/**"]},
        {"id": "tool-ask", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [f"{prefix}/{key}" for key in USER_QUERIES]},
        {"id": "tool-liveliness", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": [f"{ROOT}/{VERSION_CHUNK}/*/alive/**"]},
        {"id": "tool-inject", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"{prefix}/{key}" for key in USER_PUTS]},
        {"id": "tool-hear", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "declare_subscriber", "declare_queryable", "reply", "liveliness_token",
                      "declare_liveliness_subscriber"],
         "key_exprs": [f"{prefix}/**"]},
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": "processes", "usernames": [PROCESS_USER]}, {"id": "tools", "usernames": [TOOL_USER]}],
        "policies": [{"rules": ["process"], "subjects": ["processes"]},
                     {"rules": ["tool-read", "tool-ask", "tool-liveliness", "tool-inject", "tool-hear"],
                      "subjects": ["tools"]}],
    }


def user_may_put(keys: Keys, key: str) -> bool:
    """Whether a tool's put on ``key`` passes the router of a secure run (:func:`access_control`)."""
    return key in {f"{keys.prefix}/{allowed}" for allowed in USER_PUTS}


def router_config(endpoint: str, users_file: Path | None, lease_ms: int = LEASE_MS,
                  run: str | None = None) -> dict[str, Any]:
    """The launcher's router: listens on ``endpoint`` only; with ``users_file`` it admits only its users,
    with ``run`` too it gives them that run's rights (:func:`access_control`)."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}, "shared_memory": {"enabled": False}},
    }
    if users_file is not None:
        config["transport"]["auth"] = {"usrpwd": {"dictionary_file": str(users_file)}}
        if run is not None:
            config["access_control"] = access_control(run)
    return config


def prepare_run(folder: Path, run: str, endpoint: str, secure: bool,
                lease_ms: int = LEASE_MS) -> tuple[RunInfo, zenoh.Config]:
    """Write the run's credentials (if ``secure``), ``connection.json`` and ``process.json``; returns the
    user's :class:`RunInfo` (``connection.json``) and the router config."""
    folder.mkdir(parents=True, exist_ok=True)
    users = None
    passwords: dict[str, str | None] = {PROCESS_USER: None, TOOL_USER: None}
    if secure:
        passwords = {user: secrets.token_urlsafe(18) for user in passwords}  # 144 random bits, never ':'
        users = (folder / USERS_FILE).resolve()
        _write_private(users, "".join(f"{user}:{password}\n" for user, password in passwords.items()))
    process = RunInfo(run, endpoint, client_config(endpoint, passwords[PROCESS_USER], lease_ms, PROCESS_USER),
                      secure, folder)
    write_run_info(folder, process, PROCESS_FILE)
    info = RunInfo(run, endpoint, client_config(endpoint, passwords[TOOL_USER], lease_ms), secure, folder)
    write_run_info(folder, info)
    router = zenoh.Config.from_json5(json.dumps(router_config(endpoint, users, lease_ms, run)))
    return info, router
