"""The run folder's connection.json, and the env's answers to injects (no processes: the memory transport)."""
from __future__ import annotations

import json
import os
import re
import threading
import time

import pytest

from deploy.injecting import send_inject
from deploy.rundir import RunInfo, newest_run_dir, prepare_run, read_run_info, write_run_info
from env.process import EnvProcess
from spec.errors import MtlplanError
from spec.geometry import Polytope
from spec.keys import Keys
from spec.messages import InjectAnswer
from spec.scenario import default_scenario_path, load_scenario
from spec.transport import MemoryBus, MemoryTransport
from spec.wire import InjectCommand, decode, encode

SCENARIO = load_scenario(default_scenario_path())


def test_connection_json_round_trips_privately_and_the_newest_run_is_found(tmp_path):
    base = tmp_path / "runs"
    older, newer = base / "a", base / "b"
    first, _ = prepare_run(older, "run-a", "tcp/127.0.0.1:1", secure=True)
    time.sleep(0.01)
    second, _ = prepare_run(newer, "run-b", "tcp/127.0.0.1:2", secure=False)
    os.utime(older / "connection.json", (time.time() - 60, time.time() - 60))
    assert newest_run_dir(base) == newer
    assert read_run_info(older) == first and read_run_info(newer) == second
    assert (older / "connection.json").stat().st_mode & 0o777 == 0o600
    assert (older / "zenoh-users.txt").stat().st_mode & 0o777 == 0o600
    password = first.config["transport"]["auth"]["usrpwd"]["password"]
    assert f":{password}" in (older / "zenoh-users.txt").read_text() and len(password) >= 20
    assert "auth" not in second.config["transport"] and not second.secure
    first.zenoh_config()  # zenoh accepts it
    raw = json.loads((older / "connection.json").read_text())
    assert set(raw) == {"run", "endpoint", "config", "secure"} and raw["config"]["mode"] == "client"


def test_missing_or_bad_run_folders_say_what_is_wrong(tmp_path):
    with pytest.raises(MtlplanError, match="no run started from this folder"):
        newest_run_dir(tmp_path / "runs")
    with pytest.raises(MtlplanError, match="does not exist"):
        read_run_info(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MtlplanError, match=re.escape("connection.json does not exist")):
        read_run_info(tmp_path / "empty")
    write_run_info(tmp_path / "bad", RunInfo("run-x", "tcp/127.0.0.1:1", {}, True, tmp_path / "bad"))
    (tmp_path / "bad" / "connection.json").write_text('{"run": "x y", "endpoint": "e", "config": {}, "secure": true}')
    with pytest.raises(MtlplanError, match="not a valid name"):
        read_run_info(tmp_path / "bad")
    (tmp_path / "bad" / "connection.json").write_text("{broken")
    with pytest.raises(MtlplanError, match="cannot be read as JSON"):
        read_run_info(tmp_path / "bad")


def test_the_env_answers_every_inject_with_the_truth():
    bus = MemoryBus()
    env = EnvProcess(MemoryTransport(bus), "answers", SCENARIO)
    env.transport.responder(env.keys.inject, env._on_inject_query)
    tool = MemoryTransport(bus)
    keys = Keys("answers")
    rock = Polytope.box([0.0, -4.0], [1.0, -3.0])
    asked = {
        "good": InjectCommand("add", "rock", rock),
        "twice": InjectCommand("add", "wp1", rock),
        "missing": InjectCommand("remove", "nowhere", None),
        "far": InjectCommand("add", "far", Polytope.box([1e5, 1e5], [1e5 + 1, 1e5 + 1])),
    }
    answers: dict[str, InjectAnswer] = {}

    def ask(name: str) -> None:
        answers[name] = send_inject(tool, keys, asked[name], timeout_s=10.0)

    threads = [threading.Thread(target=ask, args=(name,)) for name in asked]
    for thread in threads:
        thread.start()
    deadline = time.monotonic() + 10
    while len(env.pending_injects) < 3 and time.monotonic() < deadline:  # "far" is refused at once
        env._handle(timeout=0.05)
    env._apply_due_changes()  # the next step applies what waits
    for thread in threads:
        thread.join(timeout=10)
    assert answers["good"].applied and answers["good"].revision == env.world.revision and "rock" in env.world.regions
    assert not answers["twice"].applied and "exists already" in answers["twice"].reason
    assert not answers["missing"].applied and "no region 'nowhere'" in answers["missing"].reason
    assert not answers["far"].applied and "outside the workspace" in answers["far"].reason
    assert decode(encode(answers["good"]), InjectAnswer) == answers["good"]
    assert env.counters.injects_applied == 1
    bus.stop()


def test_send_inject_over_zenoh_with_a_transport_or_a_bare_session(tmp_path):
    from deploy.launcher import free_port
    from spec.transport import ZenohTransport

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    info, router_config = prepare_run(tmp_path, "zinject", endpoint, secure=True)
    keys = Keys("zinject")
    asked: list[InjectCommand] = []

    def env_answer(_key: str, payload: bytes, reply) -> None:
        asked.append(decode(payload, InjectCommand))
        threading.Timer(0.2, reply, args=(encode(InjectAnswer(True, "applied at step 4", 3)),)).start()  # later

    with ZenohTransport(router_config) as env, ZenohTransport(info.zenoh_config()) as tool:
        env.responder(keys.inject, env_answer)
        command = InjectCommand("remove", "wp1", None)
        assert send_inject(tool, keys, command, timeout_s=10.0) == InjectAnswer(True, "applied at step 4", 3)
        assert send_inject(tool.session, keys, command, timeout_s=10.0).revision == 3
        with pytest.raises(MtlplanError, match="no environment of run 'other' answered"):
            send_inject(tool, Keys("other"), command, timeout_s=0.5)
    assert len(asked) == 2


def test_the_router_gives_the_user_credential_read_and_inject_rights_only(tmp_path):
    """Three real sessions on a secure run's router: the launcher's (the router itself), a process's
    (process.json) and a tool's (connection.json).  The tool's forged puts, token and queryable never reach
    the process nor the router's own subscribers; its put on env/cmd does, and it hears the run."""
    from deploy.launcher import free_port
    from deploy.rundir import read_process_info
    from spec.transport import ZenohTransport

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    info, router_config = prepare_run(tmp_path, "zacl", endpoint, secure=True)
    keys = Keys("zacl")
    assert info.config["transport"]["auth"]["usrpwd"]["user"] == "mtlplan-user"
    assert read_process_info(tmp_path).config["transport"]["auth"]["usrpwd"]["user"] == "mtlplan-process"
    assert (tmp_path / "process.json").stat().st_mode & 0o777 == 0o600
    heard: dict[str, list[tuple[str, bytes]]] = {"router": [], "process": [], "tool": []}
    sentinel = threading.Event()
    tokens: list[str] = []

    def hear(who: str):  # type: ignore[no-untyped-def]
        def on_sample(key: str, payload: bytes) -> None:
            heard[who].append((key, payload))
            if who == "process" and payload == b"last":
                sentinel.set()
        return on_sample

    with ZenohTransport(router_config) as router, \
            ZenohTransport(read_process_info(tmp_path).zenoh_config()) as process, \
            ZenohTransport(info.zenoh_config()) as tool:
        router.subscribe(keys.everything, hear("router"))
        process.subscribe(keys.everything, hear("process"))
        process.subscribe_liveliness(keys.all_alive(), lambda key, up: tokens.append(key), history=True)
        process.queryable(keys.plan("1"), lambda _key: b"the real plan")
        tool.subscribe(keys.all_states, hear("tool"))
        assert tool.wait_matching(keys.env_cmd, 10.0)
        tool.declare_token(keys.alive("agent", "9"))
        tool.queryable(keys.hub_status, lambda _key: b"forged status")
        forged_plan = tool.queryable(keys.plan("1"), lambda _key: b"forged plan")
        forged = [keys.regions, keys.state("1"), keys.control("1"), keys.plan("1"), keys.hub_cmd("1"),
                  keys.hub_status, keys.hub_event, keys.stats("env", "env")]
        for key in forged:
            tool.publish(key, b"forged")
        tool.publish(keys.env_cmd, b"last")  # after the forged ones on the same link: they would be in by then
        assert sentinel.wait(10.0)
        process.publish(keys.state("1"), b"a state")
        assert [payload for _key, payload in process.query(keys.plan("1"), 5.0)] == [b"the real plan"]
        assert process.query(keys.hub_status, 0.5) == []
        # the tool's own session answers its queries locally too, and zenoh keeps one reply per key (the
        # later): under load the local forged one could win, so it goes before the tool reads the real one
        forged_plan.undeclare()
        assert tool.query(keys.plan("1"), 5.0) == [(keys.plan("1"), b"the real plan")]  # reading is allowed
        deadline = time.monotonic() + 10.0
        while (keys.state("1"), b"a state") not in heard["tool"] and time.monotonic() < deadline:
            time.sleep(0.01)
    the_run = [(keys.env_cmd, b"last"), (keys.state("1"), b"a state")]  # the inject, then the process's own
    assert heard["process"] == the_run and heard["router"] == the_run, heard
    assert (keys.state("1"), b"a state") in heard["tool"]  # (it also hears its own forged state: local)
    assert tokens == []  # the tool's forged member
