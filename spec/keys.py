"""Zenoh key expressions of the mtlplan protocol: the only module that formats or parses them.

Every key lives under ``mtlplan/@v1/<run>/``.  The ``@v1`` chunk is a *verbatim*
chunk: zenoh's ``*`` and ``**`` never match it, so a subscriber of one protocol
version can never receive traffic of another, however wide its wildcard.

==========================  ===============================================
key (after the run prefix)  meaning
==========================  ===============================================
``env/regions``             current regions (env -> all), on change; queryable
``env/state/<agent>``       measured state of one robot at a step (env -> all)
``env/cmd``                 inject a region change (any tool -> env), no answer
``env/inject``              inject a region change and hear whether it was applied (queryable of the env)
``env/scenario``            the run's scenario text and clock (queryable of the env; ``mtlplan record``)
``agent/<id>/plan``         plan report (agent -> hub, recorder); queryable
``agent/<id>/control``      wheel commands for a step (agent -> env)
``hub/cmd/<id>``            hub command for one agent (hub -> agent)
``hub/status``              per-step group status (hub -> all)
``alive/<role>/<id>``       liveliness token of a process
``stats/<role>/<id>``       dropped-message counts of a process; queryable
``hub/event``               membership decisions of the hub (hub -> all)
==========================  ===============================================
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from spec.errors import WireError

ROOT = "mtlplan"
VERSION_CHUNK = "@v1"
ROLES = ("agent", "hub", "env", "launcher", "tool")
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def name_problem(kind: str, name: object) -> str | None:
    """Why ``name`` is not a valid single key chunk (letters, digits, ``_.-``), or None if it is."""
    if not isinstance(name, str) or not _NAME.match(name):
        return f"{kind} {name!r} is not a valid name: use 1-64 letters, digits, '_', '.' or '-'"
    return None


def check_name(kind: str, name: str) -> str:
    """Return ``name`` read from a key or message if it is valid, else raise :class:`WireError` (a name a
    user typed is checked with :func:`name_problem` and reported as a usage error)."""
    problem = name_problem(kind, name)
    if problem is not None:
        raise WireError(problem)
    return name


#: how many parsed keys one :class:`Keys` remembers
PARSED_KEYS = 4096


@dataclass(frozen=True)
class ParsedKey:
    """A key split into its parts: ``kind`` is one of the table rows, ``ident`` the agent/id chunk."""

    run: str
    #: "regions" | "state" | "env_cmd" | "env_inject" | "scenario" | "plan" | "control" | "hub_cmd" | "hub_status"
    #: | "alive" | "stats" | "hub_event"
    kind: str
    ident: str | None = None
    role: str | None = None


class Keys:
    """Builds every key of one run; ``Keys("demo").state("3")`` -> ``mtlplan/@v1/demo/env/state/3``."""

    def __init__(self, run: str) -> None:
        self.run = check_name("run name", run)
        self.prefix = f"{ROOT}/{VERSION_CHUNK}/{run}"
        self._parsed: dict[str, ParsedKey] = {}  # keys seen by parse(): every received message asks

    def _agent(self, agent_id: str) -> str:
        return check_name("agent id", agent_id)

    @property
    def everything(self) -> str:
        """Wildcard over every key of the run."""
        return f"{self.prefix}/**"

    @property
    def regions(self) -> str:
        return f"{self.prefix}/env/regions"

    def state(self, agent_id: str) -> str:
        return f"{self.prefix}/env/state/{self._agent(agent_id)}"

    @property
    def all_states(self) -> str:
        return f"{self.prefix}/env/state/*"

    @property
    def env_cmd(self) -> str:
        return f"{self.prefix}/env/cmd"

    @property
    def inject(self) -> str:
        """The env's queryable: the query carries an ``InjectCommand``, the reply an ``InjectAnswer``."""
        return f"{self.prefix}/env/inject"

    @property
    def scenario(self) -> str:
        """The env's queryable: the reply is a ``ScenarioText`` (the run's scenario and clock)."""
        return f"{self.prefix}/env/scenario"

    def plan(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{self._agent(agent_id)}/plan"

    @property
    def all_plans(self) -> str:
        return f"{self.prefix}/agent/*/plan"

    def control(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{self._agent(agent_id)}/control"

    @property
    def all_controls(self) -> str:
        return f"{self.prefix}/agent/*/control"

    def hub_cmd(self, agent_id: str) -> str:
        return f"{self.prefix}/hub/cmd/{self._agent(agent_id)}"

    @property
    def hub_status(self) -> str:
        return f"{self.prefix}/hub/status"

    def alive(self, role: str, ident: str) -> str:
        if role not in ROLES:
            raise WireError(f"liveliness role {role!r} is not one of {', '.join(ROLES)}")
        return f"{self.prefix}/alive/{role}/{check_name('process id', ident)}"

    def all_alive(self, role: str | None = None) -> str:
        return f"{self.prefix}/alive/{role}/*" if role else f"{self.prefix}/alive/**"

    def stats(self, role: str, ident: str) -> str:
        if role not in ROLES:
            raise WireError(f"stats role {role!r} is not one of {', '.join(ROLES)}")
        return f"{self.prefix}/stats/{role}/{check_name('process id', ident)}"

    @property
    def all_stats(self) -> str:
        return f"{self.prefix}/stats/**"

    @property
    def hub_event(self) -> str:
        return f"{self.prefix}/hub/event"

    def parse(self, key: str) -> ParsedKey:
        """Split a concrete key of this run; raise :class:`WireError` for anything else.

        The keys parsed well are remembered (at most :data:`PARSED_KEYS`: a run has a few per agent).
        """
        parsed = self._parsed.get(key)
        if parsed is not None:
            return parsed
        parsed = parse_key(key)
        if parsed.run != self.run:
            raise WireError(f"key {key!r} belongs to run {parsed.run!r}, not {self.run!r}")
        if len(self._parsed) < PARSED_KEYS:
            self._parsed[key] = parsed
        return parsed


_SHAPES: dict[tuple[str, ...], str] = {
    ("env", "regions"): "regions",
    ("env", "state", "*"): "state",
    ("env", "cmd"): "env_cmd",
    ("env", "inject"): "env_inject",
    ("env", "scenario"): "scenario",
    ("agent", "*", "plan"): "plan",
    ("agent", "*", "control"): "control",
    ("hub", "cmd", "*"): "hub_cmd",
    ("hub", "status"): "hub_status",
    ("alive", "*", "*"): "alive",
    ("stats", "*", "*"): "stats",
    ("hub", "event"): "hub_event",
}


def parse_key(key: str) -> ParsedKey:
    """Parse any concrete mtlplan key (``mtlplan/@v1/<run>/...``) into a :class:`ParsedKey`."""
    chunks = key.split("/")
    if len(chunks) < 4 or chunks[0] != ROOT:
        raise WireError(f"key {key!r} is not an mtlplan key (expected {ROOT}/{VERSION_CHUNK}/<run>/...)")
    if chunks[1] != VERSION_CHUNK:
        raise WireError(f"key {key!r} has protocol version {chunks[1]!r}, this is {VERSION_CHUNK}")
    run, rest = chunks[2], tuple(chunks[3:])
    check_name("run name", run)
    for shape, kind in _SHAPES.items():
        if len(shape) == len(rest) and all(s == "*" or s == r for s, r in zip(shape, rest)):
            wild = [r for s, r in zip(shape, rest) if s == "*"]
            if kind in ("alive", "stats"):
                role, ident = wild
                if role not in ROLES:
                    raise WireError(f"key {key!r}: unknown {'liveliness' if kind == 'alive' else kind} role {role!r}")
                return ParsedKey(run, kind, check_name("process id", ident), role)
            return ParsedKey(run, kind, check_name("agent id", wild[0]) if wild else None)
    raise WireError(f"key {key!r} matches no mtlplan key shape")
