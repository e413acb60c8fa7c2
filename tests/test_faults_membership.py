"""Membership over zenoh liveliness with real processes: kill -9 an agent and the hub mid-run, restart them."""
from __future__ import annotations

import os
import random
import signal
import threading
import time

import pytest
from faults_live import SCENARIOS, LiveRun, events, record_of, respawn

from spec.health import HubEvent
from spec.scenario import load_scenario
from spec.wire import HubStatus, decode

pytestmark = pytest.mark.slow


class Watch:
    """What the test's own session sees: liveliness changes (with times) and the latest hub status."""

    def __init__(self, run: LiveRun) -> None:
        self.lock = threading.Lock()
        self.tokens: list[tuple[float, str, bool]] = []
        self.status: HubStatus | None = None
        self.hub_events: list[HubEvent] = []
        session = run.session()
        session.subscribe(run.keys.hub_event, lambda _key, payload: self.hub_events.append(decode(payload, HubEvent)))
        session.subscribe_liveliness(run.keys.all_alive(), self._alive, history=False)
        session.subscribe(run.keys.hub_status, self._status)

    def _alive(self, key: str, alive: bool) -> None:
        with self.lock:
            self.tokens.append((time.monotonic(), key.rsplit("/", 2)[-2] + "/" + key.rsplit("/", 1)[-1], alive))

    def _status(self, _key: str, payload: bytes) -> None:
        self.status = decode(payload, HubStatus)

    def team_is(self, agents: list[str], timeout_s: float = 120.0) -> None:
        """Wait until the hub announces that it coordinates exactly ``agents``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(e.kind == "team_changed" and list(e.agents) == agents for e in list(self.hub_events)):
                return
            time.sleep(0.02)
        raise AssertionError(f"the hub never coordinated {agents}: {self.hub_events}")

    def released_without(self, agent: str, timeout_s: float = 120.0) -> None:
        """Wait for a released hub status whose assignment no longer names ``agent``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self.status
            if status is not None and status.released and agent not in status.assignment.values():
                return
            time.sleep(0.02)
        raise AssertionError(f"no released status without agent {agent}: {self.status}")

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


def test_a_killed_agent_is_replaced_and_rejoins(tmp_path):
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
        watch.team_is(list(scenario.agent_ids))  # back in the team
        code = run.finish()
        for proc in restarted:
            assert proc.wait(timeout=30) == 0, (tmp_path / "agent-again.log").read_text()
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


def test_a_killed_hub_is_restarted_by_the_launcher_and_the_agents_are_on_time_again(tmp_path):
    """(The hub used to be started again by hand here: on a loaded machine that hub could come up after
    the run had ended, find no agent and wait 120 s for them -- the flaky 30 s timeout.)"""
    scenario = load_scenario(SCENARIOS / "reach3.toml")
    out = tmp_path / "out"
    run = LiveRun(str(SCENARIOS / "reach3.toml"), "--realtime", "--out", str(out), cwd=tmp_path)
    watch = Watch(run)
    run.wait_for_step(2)
    hub = run.child("hub")
    assert watch.lost_after("hub/hub", kill(hub)) < 1.0
    code = run.finish()
    assert code == 0, "\n".join(run.lines[-12:] + run.errors[-5:])
    errors = "\n".join(run.errors)
    assert f"hub hub (pid {hub}) was killed by SIGKILL" in errors and "restarting it" in errors
    record = record_of(out)
    assert record["runtime"]["complete"] and record["group"]["satisfied"]
    assert all(a["satisfied"] for a in record["agents"].values())
    (hub_lost,) = events(record, "hub_lost")
    (hub_back,) = events(record, "hub_back")
    (resumed,) = events(record, "resumed")
    assert hub_lost["step"] <= hub_back["step"] <= resumed["step"] < scenario.horizon
    assert f"from the {len(scenario.agents)} plans the agents reported" in resumed["detail"]
    after = [h for h in record["hub"] if h["step"] > resumed["step"]]
    # the restarted hub coordinates again: it releases steps and ends released. (On a loaded machine an
    # agent's re-plans may run out of their realtime budget for a few steps after the take-over; those
    # steps are unreleased, named in the status note, and the robots keep the plans the hub last released.)
    assert after and after[-1]["released"] and sum(h["rounds"] for h in after) >= len(after)
    assert all(h["released"] or "ran out of planning time" in h["note"] for h in after), after
    missed = events(record, "deadline_missed")
    assert not [e for e in missed if hub_lost["step"] < e["step"] < hub_back["step"]]
    # on time again within two steps of the take-over (a restarted hub does not know the executed past:
    # the agents shift its re-plans one step ahead from their own; they keep the coordination they hold,
    # so the re-plans are warm and within the realtime budget)
    # A later step may still be late for the reason any realtime step can be: the robots track only plans
    # the hub has released, and a cycle that needs several rounds (a collision to resolve) can end after
    # the next state. Those steps are named by the hub's record (more than one round, or no verdict yet).
    cycles = {h["step"]: h["rounds"] for h in record["hub"]}

    def coordinating(step: int) -> bool:
        return any(cycles.get(k, 2) > 1 for k in (step - 1, step))

    late = [e for e in missed if e["step"] > resumed["step"] + 2 and not coordinating(e["step"])]
    assert not late, f"not on time within two steps of the hub's take-over: {late[:3]}"


def test_lockstep_goes_on_when_an_agent_and_then_the_hub_are_killed(tmp_path):
    """One lockstep run, two faults (one run instead of three, for the suite's time): kill -9 an agent at a
    seeded random step, then, once the hub has released the survivors' plans that take over its role, kill
    the hub; the robots keep to those released plans, the launcher restarts the hub, and the run ends
    complete with the survivors' specs and the Type II task held."""
    scenario = load_scenario(SCENARIOS / "reach3.toml")
    rng = random.Random(1)
    step, victim = rng.randint(1, scenario.horizon // 2), rng.choice(scenario.agent_ids)
    survivors = [a for a in scenario.agent_ids if a != victim]
    out = tmp_path / "out"
    run = LiveRun(str(SCENARIOS / "reach3.toml"), "--out", str(out), cwd=tmp_path)
    watch = Watch(run)
    run.wait_for_step(step)
    pid = run.child("agent", victim)
    assert watch.lost_after(f"agent/{victim}", kill(pid)) < 1.0
    watch.team_is(survivors)
    watch.released_without(victim)  # the survivors' plans that take over the victim's role are out
    hub = run.child("hub")
    kill(hub)
    code = run.finish(timeout_s=240)
    # 0 or 1: whether a run whose agent died (its own spec unmet) is a success is the verdict's business
    assert code in (0, 1), "\n".join(run.lines[-12:] + run.errors[-5:])
    assert f"hub hub (pid {hub}) was killed by SIGKILL" in "\n".join(run.errors)
    record = record_of(out)
    assert record["runtime"]["complete"]
    assert all(record["agents"][a]["satisfied"] is not False for a in survivors)
    assert record["group"]["satisfied"]  # reach3's Type II task needs two robots: the survivors take it
    (lost,) = events(record, "agent_lost")
    assert lost["agents"] == [victim]
    team = [e for e in events(record, "team_changed") if e.get("source") == "hub"]
    assert team and team[0]["agents"] == survivors
    assert record["min_separation"] >= 0.9 * scenario.safety_radius  # the parked robot is an obstacle too
    # the hub: lost, started again by the launcher, and silent while it was gone
    (hub_lost,) = events(record, "hub_lost")
    assert hub_lost["step"] < record["runtime"]["steps"]
    assert sum(p["role"] == "hub" for p in record["processes"]) == 2
    back = events(record, "hub_back")
    if back:  # the run may end before the new hub is up (lockstep runs fast without the hub)
        silent = [h for h in record["hub"] if hub_lost["step"] + 1 < h["step"] < back[0]["step"]]
        assert not silent
