"""``mtlplan record`` without processes: a fake env on the in-memory bus (the live two-host run is
tests/test_runtime_netns.py).  The scenario comes from the wire, a late join says what it missed and
invents nothing, Ctrl-C writes what there is, nothing answering is one sentence naming what was awaited."""
import json

import numpy as np
import pytest

from deploy.journal import Journal
from deploy.recording import JoinedRecorder
from spec.errors import MtlplanError, WireError
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario
from spec.transport import MemoryBus, MemoryTransport
from spec.wire import AgentState, Control, RegionsUpdate, ScenarioText, decode, encode

PATH = default_scenario_path()
SCENARIO = load_scenario(PATH)
KEYS = Keys("field")


def fake_env(bus: MemoryBus, regions: RegionsUpdate | None = None) -> MemoryTransport:
    """An env that answers the scenario query and (given) the regions query; the test feeds its robots."""
    env = MemoryTransport(bus)
    answer = encode(ScenarioText(str(PATH), PATH.read_text(encoding="utf-8"), "lockstep"))
    env.queryable(KEYS.scenario, lambda _key: answer)
    if regions is not None:
        env.queryable(KEYS.regions, lambda _key: encode(regions))
    return env


def drive(env: MemoryTransport, first: int) -> None:
    """Every robot's state from step ``first`` to H (standing still) and a control for each step but H."""
    for k in range(first, SCENARIO.horizon + 1):
        for agent in SCENARIO.agents:
            x, y = float(agent.start[0]), float(agent.start[1])
            path = tuple((x, y) for _ in range(10)) if k else ()
            env.publish(KEYS.state(agent.id), encode(AgentState(agent.id, k, k * SCENARIO.dt, (x, y, 0.0), 0.0,
                                                                0, (), path)))
            if k < SCENARIO.horizon:
                env.publish(KEYS.control(agent.id), encode(Control(agent.id, k, k, (0.0, 0.0), ((0.0, 0.0),) * 10,
                                                                   0.0, 0.01, 0.02)))


def test_the_scenario_message_round_trips_and_refuses_what_cannot_be_a_run():
    text = PATH.read_text(encoding="utf-8")
    assert decode(encode(ScenarioText("a.toml", text, "realtime")), ScenarioText).text == text
    with pytest.raises(WireError, match="clock"):
        ScenarioText("a.toml", text, "sometimes")
    with pytest.raises(WireError, match="characters"):
        ScenarioText("a.toml", "x" * 1_000_001, "lockstep")
    assert KEYS.parse(KEYS.scenario).kind == "scenario"


def test_joining_late_records_from_the_first_step_seen_and_leaves_the_rest_absent(tmp_path):
    bus = MemoryBus()
    moved = {**SCENARIO.regions, "wp1": SCENARIO.regions["wp1"].translate(np.array([1.0, 0.0]))}
    env = fake_env(bus, RegionsUpdate(3, 1.5, 1, moved, "scripted move wp1"))  # a change before the join
    lines: list[str] = []

    def say(text: str) -> None:
        lines.append(text)
        if text.startswith("record field"):  # subscribed and caught up: now the run goes on, from step 5
            drive(env, 5)

    with MemoryTransport(bus) as transport:
        record = JoinedRecorder(transport, KEYS, tmp_path, timeout_s=5.0, say=say).run()
    env.close()
    joined = record["runtime"]["joined"]
    assert joined["recorded_from_step"] == 5 and joined["missed"].startswith("steps 0..4 happened before it joined")
    assert record["runtime"]["clock"] == "lockstep" and not record["runtime"]["complete"]
    for entry in record["agents"].values():
        assert entry["states"][:5] == [None] * 5 and all(s is not None for s in entry["states"][5:])
        assert entry["inputs"][:5] == [None] * 5 and entry["driven_steps"] == list(range(5, SCENARIO.horizon))
        assert entry["dense"]["outputs"][:41] == [None] * 41  # no motion made up before the sub-steps into step 5
    assert any("cannot be judged" in f for f in record["verdict"]["failures"])
    history = record["regions_history"]  # the scenario's own regions, then those in force at the join: exact
    assert [h["step"] for h in history] == [0, 3] and history[0]["regions"] == record["regions"]
    assert history[1]["regions"]["wp1"] == moved["wp1"].to_dict() != history[0]["regions"]["wp1"]
    assert not [e for e in record["events"] if e["kind"] == "regions_changed"]  # before the join: not seen happen
    on_disk = json.loads((tmp_path / "record.json").read_text())
    assert on_disk["runtime"]["joined"] == joined and (tmp_path / "paths.png").stat().st_size > 10_000
    assert (tmp_path / "scenario.toml").read_text() == PATH.read_text(encoding="utf-8")


def test_ctrl_c_writes_the_partial_record_and_says_so(tmp_path):
    bus = MemoryBus()
    env = fake_env(bus)
    lines: list[str] = []

    def say(text: str) -> None:
        lines.append(text)
        if text.startswith("record field"):
            drive(env, 0)
            raise KeyboardInterrupt

    with MemoryTransport(bus) as transport, pytest.raises(KeyboardInterrupt):
        JoinedRecorder(transport, KEYS, tmp_path, timeout_s=5.0, say=say).run()
    env.close()
    record = json.loads((tmp_path / "record.json").read_text())
    assert record["runtime"]["interrupted"] == "SIGINT" and record["runtime"]["failure"].startswith("interrupted")
    assert any("a partial record" in line for line in lines)


def test_nothing_answering_names_what_was_awaited_and_who_is_there(tmp_path):
    bus = MemoryBus()
    hub = MemoryTransport(bus)
    with MemoryTransport(bus) as transport:
        with pytest.raises(MtlplanError, match=r"env/scenario.*nothing of any run answered"):
            JoinedRecorder(transport, KEYS, tmp_path, timeout_s=0.3, say=lambda _t: None).run()
        hub.declare_token(Keys("other").alive("hub", "hub"))
        with pytest.raises(MtlplanError, match=r"no process of run 'field' is alive: unknown run\? runs alive here: "
                                               r"other"):
            JoinedRecorder(transport, KEYS, tmp_path, timeout_s=0.3, say=lambda _t: None).run()
        hub.declare_token(KEYS.alive("hub", "hub"))
        with pytest.raises(MtlplanError, match=r"alive in the run: hub, but no env answered"):
            JoinedRecorder(transport, KEYS, tmp_path, timeout_s=0.3, say=lambda _t: None).run()
    hub.close()
    assert not (tmp_path / "record.json").exists()


def test_the_journal_gives_back_exactly_what_went_in(tmp_path):
    journal = Journal(tmp_path / "j.jsonl")
    values = [0.1 + 0.2, 1e-300, -2.5e17, 1 / 3]
    for k, v in enumerate(values):
        journal.append({"path": "1", "step": k, "points": [[v, -v]]})
    assert [e["points"][0][0] for e in journal.entries()] == values  # bit for bit
    journal.append({"nominal": "1", "step": 9, "states": [[1.0]]})
    assert len(list(journal.entries())) == 5
    journal.close()
    assert len((tmp_path / "j.jsonl").read_text().splitlines()) == 5


def test_processes_on_two_hosts_with_the_same_pid_keep_their_own_counts():
    from deploy.record import Recorder
    from spec.health import ProcessStats

    recorder = Recorder(KEYS, SCENARIO)
    recorder._stats(ProcessStats("agent", "1", 4242, 3, {"peak_rss_kib": 61440}, True))
    recorder._stats(ProcessStats("agent", "2", 4242, 5, {"peak_rss_kib": 71680}, True))  # another host, same pid
    rows = recorder._with_counts([{"role": "agent", "id": a, "pid": 4242} for a in ("1", "2")])
    assert [(r["dropped_messages"], r["max_rss_mb"]) for r in rows] == [(3, 60.0), (5, 70.0)]
    recorder.close()


def test_the_command_refuses_before_connecting_what_cannot_work(tmp_path, capsys):
    from deploy.cli import main

    assert main(["record"]) == 2
    assert "give --run NAME" in capsys.readouterr().err
    (tmp_path / "journal.jsonl").write_text("")  # a run folder being written
    assert main(["record", "--run", "x", "--out", str(tmp_path), "-e", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mtlplan: error: record:") and "journal.jsonl" in err and "\n" not in err
