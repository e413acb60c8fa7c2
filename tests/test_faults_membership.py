"""Membership over zenoh liveliness with real processes: kill -9 an agent and the hub mid-run, restart them."""
from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from faults_live import SCENARIOS, LiveRun, events, record_of, respawn
from spec.scenario import load_scenario
from spec.wire import HubStatus, decode

pytestmark = pytest.mark.slow


class Watch:
    """What the test's own session sees: liveliness changes (with times) and the latest hub status."""

    def __init__(self, run: LiveRun) -> None:
        self.lock = threading.Lock()
        self.tokens: list[tuple[float, str, bool]] = []
        self.status: HubStatus | None = None
        session = run.session()
        session.subscribe_liveliness(run.keys.all_alive(), self._alive, history=False)
        session.subscribe(run.keys.hub_status, self._status)

    def _alive(self, key: str, alive: bool) -> None:
        with self.lock:
            self.tokens.append((time.monotonic(), key.rsplit("/", 2)[-2] + "/" + key.rsplit("/", 1)[-1], alive))

    def _status(self, _key: str, payload: bytes) -> None:
        self.status = decode(payload, HubStatus)

    def lost_after(self, who: str, since: float, timeout_s: float = 3.0) -> float:
        """Seconds from ``since`` until ``who``'s token went away."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                gone = [t for t, k, alive in self.tokens if k == who and not alive and t >= since]
            if gone:
                return gone[0] - since
            time.sleep(0.01)
        raise AssertionError(f"{who} still alive {timeout_s} s after the kill")


def kill(pid: int) -> float:
    os.kill(pid, signal.SIGKILL)
    return time.monotonic()


def test_a_killed_agent_is_replaced_and_rejoins_and_a_killed_hub_resyncs(tmp_path):
    scenario = load_scenario(SCENARIOS / "faults6.toml")
    out = tmp_path / "out"
    run = LiveRun(str(SCENARIOS / "faults6.toml"), "--realtime", "--out", str(out), cwd=tmp_path)
    restarted = []
    try:
        watch = Watch(run)
        run.wait_for_step(3)
        victim = watch.status.assignment["wp3"]  # an agent with a role: the hub must hand it to another
        pid = run.child("agent", victim)
        command = run.command_of(pid)
        assert watch.lost_after(f"agent/{victim}", kill(pid)) < 1.0  # noticed within the 1 s lease
        time.sleep(1.0)
        restarted.append(respawn(command, tmp_path, tmp_path / "agent-again.log"))
        run.wait_for_step(13)
        hub = run.child("hub")
        hub_command = run.command_of(hub)
        assert watch.lost_after("hub/hub", kill(hub)) < 1.0
        time.sleep(1.0)
        restarted.append(respawn(hub_command, tmp_path, tmp_path / "hub-again.log"))
        code = run.finish()
        for proc in restarted:
            assert proc.wait(timeout=30) == 0, (tmp_path / "hub-again.log").read_text()
    finally:
        for proc in restarted:
            if proc.poll() is None:
                proc.kill()
    assert code == 0, "\n".join(run.lines[-12:] + run.errors[-5:])
    assert f"agent {victim} (pid {pid}) was killed by SIGKILL" in "\n".join(run.errors)
    record = record_of(out)
    assert record["runtime"]["complete"] and record["group"]["satisfied"]
    assert all(a["satisfied"] for a in record["agents"].values())
    # the agent: lost, its role re-assigned among the others, back with the same id, in the team again
    (lost,) = events(record, "agent_lost")
    (joined,) = events(record, "agent_joined")
    assert lost["agents"] == [victim] and joined["agents"] == [victim] and lost["step"] < joined["step"]
    teams = [e for e in events(record, "team_changed") if e["source"] == "hub"]
    assert teams[0]["agents"] == [a for a in scenario.agent_ids if a != victim] and teams[0]["step"] >= lost["step"]
    assert any(victim in e["agents"] for e in events(record, "reassigned") if e["step"] <= joined["step"])
    assert any(e["agents"] == list(scenario.agent_ids) for e in teams if e["step"] >= joined["step"])
    # the hub: lost, back, resumed from the agents' plans, and coordinating every step again
    (hub_lost,) = events(record, "hub_lost")
    (hub_back,) = events(record, "hub_back")
    (resumed,) = events(record, "resumed")
    assert hub_lost["step"] <= hub_back["step"] <= resumed["step"] < scenario.horizon
    assert f"from the {len(scenario.agents)} plans the agents reported" in resumed["detail"]
    after = [h for h in record["hub"] if h["step"] > resumed["step"]]
    assert after and all(h["released"] for h in after) and sum(h["rounds"] for h in after) >= len(after)
    assert not [e for e in events(record, "deadline_missed") if hub_lost["step"] < e["step"] < hub_back["step"]]


def test_agents_keep_executing_their_plans_while_the_hub_is_gone(tmp_path):
    out = tmp_path / "out"
    run = LiveRun(str(SCENARIOS / "reach3.toml"), "--out", str(out), cwd=tmp_path)
    run.wait_for_step(2)
    kill(run.child("hub"))
    assert run.finish() == 0, "\n".join(run.lines[-12:] + run.errors[-5:])
    record = record_of(out)
    (lost,) = events(record, "hub_lost")
    assert lost["step"] < record["runtime"]["steps"] and not events(record, "hub_back")
    assert record["runtime"]["complete"] and record["group"]["satisfied"]
    assert all(a["satisfied"] for a in record["agents"].values())
    assert max(h["step"] for h in record["hub"]) <= lost["step"] + 1  # no hub verdicts after it died
