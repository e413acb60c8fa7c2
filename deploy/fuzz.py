"""Bad payloads for every subscribed key of a run: random, mutated, foreign -- and never valid.

:func:`bad_payloads` draws, for one key, payloads that each subscriber of that
key must drop: starting from a valid message of the type expected there
(:func:`samples`), it applies one of :data:`MUTATIONS`:

- bytes: random bytes, a truncated payload, trailing bytes, flipped bytes;
- envelope: another protocol version, an unknown or an unexpected type name,
  a missing or extra envelope key, a body that is not a map, nesting too deep;
- body: a missing field, a field of the wrong type, NaN or +-inf somewhere;
- foreign: an agent not in the scenario, another run, a step beyond the
  horizon, an absurd speed or size, a polytope of the wrong dimension.

Every candidate is invalid *by construction*; byte flips, which might by
chance produce a valid message, are kept only when msgpack itself (not the
code under test) shows the envelope broken.  So a subscriber must count every
payload drawn here as dropped, and none may change its state.

:func:`attack` (``python -m deploy.fuzz RUN_DIR PAYLOADS``) is the attacker of
``mtlplan bench faults``: a process of its own that joins a run with its
credential and publishes payloads stored by :func:`write_payloads`.
"""
from __future__ import annotations

import copy
import math
import random
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from spec.geometry import Polytope
from spec.keys import Keys
from spec.messages import AddConstraints, DropConstraints, HubCommand, HubConstraint, PlanReport, Replan
from spec.scenario import Scenario
from spec.wire import PROTOCOL_VERSION, AgentState, Control, HubStatus, InjectCommand, RegionsUpdate, message_types

Body = dict[str, Any]


def samples(scenario: Scenario, run: str, agent: str) -> dict[str, Any]:
    """One valid message per key kind (``state``, ``control``, ``plan``, ``hub_cmd``, ``hub_status``,
    ``regions``, ``env_cmd``), about ``agent``; they are only ever sent mutated."""
    d = scenario.dynamics
    h = scenario.horizon
    nx, nu = d.A.shape[0], d.B.shape[1]
    box = Polytope.box([0.0, 0.0], [1.0, 1.0])
    states = np.zeros((h + 1, nx))
    return {
        "state": AgentState(agent, 1, scenario.dt, (0.5, -0.5, 0.1), 0.3, 0, ()),
        "control": Control(agent, 1, 1, (0.1, 0.0), ((0.4, 0.3),) * 4, 0.01, 0.02, 0.03, False, "feasible", 0.2),
        "plan": PlanReport(run, agent, 1, 0, "feasible", states @ d.C.T, states, np.zeros((h, nu)), 0.25, 1.5,
                           (2, 3), None, 2, 4, 0.1, ("reach",)),
        "hub_cmd": HubCommand(run, agent, 1, (DropConstraints("group/"),
                                              AddConstraints((HubConstraint("reach", 2, box, "group/1/", "x"),)),
                                              Replan(0, None, 0.3))),
        "hub_status": HubStatus(1, 0.2, {"wp1": agent}, 2, True, "satisfied"),
        "regions": RegionsUpdate(1, scenario.dt, 1, {"fuzz": box, **scenario.regions}, "fuzz"),
        "env_cmd": InjectCommand("add", "fuzzrock", box, "fuzz"),
    }


def _envelope(message: Any) -> Body:
    return {"v": PROTOCOL_VERSION, "type": type(message).__name__, "body": copy.deepcopy(message.to_dict())}


def _pack(value: Any) -> bytes:
    return msgpack.packb(value, use_bin_type=True)


def _looks_valid(data: bytes, type_name: str) -> bool:
    """msgpack's own verdict: an envelope of this version and type (so a byte flip may have kept it valid)."""
    try:
        value = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # noqa: BLE001 - msgpack raises several unrelated types; any of them means invalid
        return False
    return (isinstance(value, dict) and set(value) == {"v", "type", "body"} and value["v"] == PROTOCOL_VERSION
            and value["type"] == type_name)


def _leaves(value: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _leaves(v, (*path, i))
    else:
        yield path, value


def _set(body: Any, path: tuple, value: Any) -> None:
    for part in path[:-1]:
        body = body[part]
    body[path[-1]] = value


def _confused(value: Any) -> Any:
    """A value of another kind than ``value`` (never one the field's decoder accepts)."""
    if isinstance(value, bool):
        return 1
    if isinstance(value, str):
        return 12345
    if isinstance(value, int):
        return "12"
    if isinstance(value, float):
        return "1.5x"
    if isinstance(value, list):
        return {"x": 1}
    return [1, 2] if isinstance(value, dict) else {"x": 1}


# each mutation: (rng, envelope of a valid message, scenario) -> payload bytes, or None when it does not apply

def _random_bytes(rng: random.Random, env: Body, _sc: Scenario) -> bytes | None:
    data = rng.randbytes(rng.randint(0, 256))
    return None if _looks_valid(data, env["type"]) else data


def _truncated(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    data = _pack(env)
    return data[: rng.randrange(len(data))]


def _trailing(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    return _pack(env) + rng.randbytes(rng.randint(1, 8))


def _flipped(rng: random.Random, env: Body, _sc: Scenario) -> bytes | None:
    data = bytearray(_pack(env))
    for _ in range(rng.randint(1, 3)):
        data[rng.randrange(len(data))] ^= rng.randint(1, 255)
    return None if _looks_valid(bytes(data), env["type"]) else bytes(data)


def _version(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    return _pack({**env, "v": rng.choice([0, 2, 99, -1, "1", None, [1], True])})


def _type_name(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    others = [n for n in message_types() if n != env["type"]]
    return _pack({**env, "type": rng.choice(["Nope", "", 5, None, *others])})


def _envelope_shape(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    choice = rng.randrange(5)
    if choice == 0:
        gone = rng.choice(sorted(env))
        return _pack({k: v for k, v in env.items() if k != gone})
    if choice == 1:
        return _pack({**env, "extra": 1})
    if choice == 2:
        return _pack({**env, "body": rng.choice([[1, 2], 7, "body", None])})
    if choice == 3:
        return _pack(rng.choice([[env], 3, "envelope", None, 1.5]))
    deep: Any = 0
    for _ in range(40):
        deep = [deep]
    body = dict(env["body"])
    body[rng.choice(sorted(body))] = deep
    return _pack({**env, "body": body})


def _missing_field(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    body = dict(env["body"])
    del body[rng.choice(sorted(body))]
    return _pack({**env, "body": body})


def _wrong_type(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    body = dict(env["body"])
    name = rng.choice(sorted(body))
    body[name] = _confused(body[name])
    return _pack({**env, "body": body})


def _non_finite(rng: random.Random, env: Body, _sc: Scenario) -> bytes | None:
    floats = [path for path, v in _leaves(env["body"]) if isinstance(v, float)]
    if not floats:
        return None
    body = copy.deepcopy(env["body"])
    _set(body, rng.choice(floats), rng.choice([math.nan, math.inf, -math.inf]))
    return _pack({**env, "body": body})


def _foreign(rng: random.Random, env: Body, sc: Scenario) -> bytes | None:
    """Well-typed but not of this run: unknown agent, other run, step past H, absurd numbers or shapes."""
    body = copy.deepcopy(env["body"])
    options: list[Callable[[], None]] = []
    if "agent" in body:
        options.append(lambda: body.__setitem__("agent", rng.choice(["ghost", "99", "x" * 60])))
    if "run" in body:
        options.append(lambda: body.__setitem__("run", "another-run"))
    for name in ("step", "from_step"):
        if name in body:
            def absurd_step(name: str = name) -> None:
                body[name] = rng.choice([sc.horizon + 1, 10**9, 2**63])

            options.append(absurd_step)
    if "speed" in body:
        options.append(lambda: body.__setitem__("speed", 1e6))
    if "pose" in body:
        options.append(lambda: body.__setitem__("pose", [1e7, 0.0, 0.0]))
    if "wheels" in body:
        options.append(lambda: body.__setitem__("wheels", [[1e6, 1e6]] * 4))
    if "outputs" in body:
        options.append(lambda: body.__setitem__("outputs", [[0.0, 0.0]] * (sc.horizon + 7)))
    if "assignment" in body:
        options.append(lambda: body.__setitem__("assignment", {"wp1": "ghost"}))
    if "regions" in body:
        options.append(lambda: body.__setitem__("regions", {"cube": _cube()}))
    if "polytope" in body:
        options.append(lambda: body.__setitem__("polytope", _cube()))
    if "region" in body:
        options.append(lambda: body.__setitem__("region", rng.choice(["9lives", "a b", "", "x" * 100])))
    if "actions" in body:
        options.append(lambda: body["actions"][-1].__setitem__("from_step", sc.horizon + 3))
        options.append(lambda: body["actions"][1]["constraints"][0].__setitem__("step", sc.horizon + 1))
        options.append(lambda: body["actions"][1]["constraints"][0].__setitem__("polytope", _cube()))
    if not options:
        return None
    rng.choice(options)()
    return _pack({**env, "body": body})


def _cube() -> dict[str, list]:
    return Polytope.box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]).to_dict()


def _oversized(rng: random.Random, env: Body, _sc: Scenario) -> bytes:
    """Payloads beyond the size limits: a 5 MB blob or a 300,000-element array."""
    if rng.random() < 0.2:
        return _pack({**env, "body": {"blob": b"\0" * (5 * 1024 * 1024)}})
    body = dict(env["body"])
    body[rng.choice(sorted(body))] = [0.0] * 300_000
    return _pack({**env, "body": body})


MUTATIONS: dict[str, tuple[float, Callable[[random.Random, Body, Scenario], bytes | None]]] = {
    # name: (relative weight, mutation)
    "random_bytes": (3.0, _random_bytes),
    "truncated": (2.0, _truncated),
    "trailing": (1.0, _trailing),
    "flipped": (3.0, _flipped),
    "version": (1.0, _version),
    "type_name": (1.0, _type_name),
    "envelope": (1.0, _envelope_shape),
    "missing_field": (2.0, _missing_field),
    "wrong_type": (3.0, _wrong_type),
    "non_finite": (2.0, _non_finite),
    "foreign": (3.0, _foreign),
    "oversized": (0.02, _oversized),
}


def bad_payloads(rng: random.Random, message: Any, scenario: Scenario) -> Iterator[tuple[str, bytes]]:
    """An endless stream of ``(mutation name, payload)``, each invalid for ``message``'s type and key."""
    env = _envelope(message)
    names = list(MUTATIONS)
    weights = [MUTATIONS[n][0] for n in names]
    while True:
        name = rng.choices(names, weights)[0]
        payload = MUTATIONS[name][1](rng, env, scenario)
        if payload is not None:
            yield name, payload


def key_kinds(keys: Keys, scenario: Scenario) -> dict[str, list[str]]:
    """Every concrete key a run's processes subscribe to, by kind."""
    agents = scenario.agent_ids
    return {"state": [keys.state(a) for a in agents], "control": [keys.control(a) for a in agents],
            "plan": [keys.plan(a) for a in agents], "hub_cmd": [keys.hub_cmd(a) for a in agents],
            "hub_status": [keys.hub_status], "regions": [keys.regions], "env_cmd": [keys.env_cmd]}


def garbage(keys: Keys, scenario: Scenario, per_key: int, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """``per_key`` bad payloads for every subscribed key of the run, interleaved (``(key, payload)``)."""
    rng = random.Random(seed)
    streams = []
    for kind, concrete in key_kinds(keys, scenario).items():
        for key in concrete:
            ident = keys.parse(key).ident or scenario.agent_ids[0]
            streams.append((key, bad_payloads(rng, samples(scenario, keys.run, ident)[kind], scenario)))
    for _ in range(per_key):
        for key, stream in streams:
            yield key, next(stream)[1]


def subscribers(keys: Keys, scenario: Scenario) -> Mapping[str, list[str]]:
    """Which process decodes the payloads of each key: ``{key: ["hub", "agent/1", "recorder", ...]}``."""
    out: dict[str, list[str]] = {}
    for a in scenario.agent_ids:
        out[keys.state(a)] = ["hub", f"agent/{a}", "recorder"]
        out[keys.control(a)] = ["env", "recorder"]
        out[keys.plan(a)] = ["hub", "recorder"]
        out[keys.hub_cmd(a)] = [f"agent/{a}"]
    out[keys.hub_status] = ["env", *(f"agent/{a}" for a in scenario.agent_ids), "recorder"]
    out[keys.regions] = ["hub", "recorder"]
    out[keys.env_cmd] = ["env"]
    return out


# ---------------------------------------------------------------------------
# the attacker as a process of its own: ``python -m deploy.fuzz RUN_DIR PAYLOADS``

#: after its last put the attacker waits at most this long for its payloads to have left (a query round trip)
FLUSH_S = 30.0


def write_payloads(path: Path, payloads: Iterable[tuple[str, bytes]]) -> int:
    """Store ``(key, payload)`` pairs for :func:`attack` (msgpack, one pair after another); returns the count."""
    count = 0
    with open(path, "wb") as out:
        for key, payload in payloads:
            out.write(_pack([key, payload]))
            count += 1
    return count


def read_payloads(path: Path) -> list[tuple[str, bytes]]:
    """The pairs :func:`write_payloads` stored at ``path``."""
    with open(path, "rb") as source:
        return [(str(key), bytes(payload)) for key, payload in msgpack.Unpacker(source, raw=False, max_buffer_size=0)]


def attack(run_dir: Path, payloads: Path) -> None:
    """Join the run of ``run_dir`` with its user credential (``connection.json``: in a secure run the router
    refuses its puts on every key but ``env/cmd``), load the pairs stored at ``payloads`` (the file is
    removed), say ``ready`` on stdout, wait for a line on stdin, publish them all, and report
    ``sent N payloads in S s``.  An attacker is a process of its own: its CPU is not the launcher's, and its
    sending does not take the launcher's interpreter lock from the recorder."""
    from deploy.rundir import read_run_info
    from spec.transport import ZenohTransport

    pairs = read_payloads(payloads)
    payloads.unlink()
    info = read_run_info(run_dir)
    with ZenohTransport(info.zenoh_config()) as session:
        for key in {key for key, _ in pairs}:
            session.wait_matching(key, 5.0)
        print("ready", flush=True)
        sys.stdin.readline()
        started = time.monotonic()
        sent = 0
        try:
            for key, payload in pairs:
                session.publish(key, payload)
                sent += 1
        except Exception as err:  # noqa: BLE001 - the run ended under us: the router is gone
            print(f"stopped: {type(err).__name__}", flush=True)
        elapsed = time.monotonic() - started
        # closing the session at once would drop what its queue still holds: the router answers a query only
        # after the puts before it on this link (the env's regions queryable is there for the whole run)
        session.query(Keys(info.run).regions, timeout_s=FLUSH_S)
        print(f"sent {sent} payloads in {elapsed:.2f} s", flush=True)


if __name__ == "__main__":
    attack(Path(sys.argv[1]), Path(sys.argv[2]))
