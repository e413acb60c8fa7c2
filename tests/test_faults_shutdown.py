"""Clean shutdown of ``mtlplan run``: Ctrl-C / SIGTERM stop every child within 5 s, flush the record, exit
130 / 143; a crashed child is reported (which and why); a killed launcher leaves no orphans either."""
from __future__ import annotations

import os
import signal
import time

import pytest
from faults_live import LiveRun, alive, events, record_of
from test_faults_fuzz import CaptureTransport

from deploy.lifeline import survivors

pytestmark = pytest.mark.slow


def started(run: LiveRun, count: int = 5, timeout_s: float = 60.0) -> list[int]:
    """The launcher's children once all ``count`` are up (waited for: a whole lockstep run of the default
    scenario takes about 4 s now, so after a fixed 3 s it could be over)."""
    deadline = time.monotonic() + timeout_s
    while len(run.children()) < count:
        assert time.monotonic() < deadline and run.proc.poll() is None, run.lines + run.errors
        time.sleep(0.02)
    return list(run.children())


def stopped_within(pids: list[int], seconds: float) -> float:
    """Seconds until none of ``pids`` runs any more (fails after ``seconds``)."""
    started = time.monotonic()
    while any(alive(p) for p in pids):
        assert time.monotonic() - started < seconds, [p for p in pids if alive(p)]
        time.sleep(0.05)
    return time.monotonic() - started


@pytest.mark.parametrize("sig, code, clock", [(signal.SIGINT, 130, "--realtime"), (signal.SIGTERM, 143, "--lockstep")])
def test_a_signal_stops_every_child_and_keeps_a_partial_record(tmp_path, sig, code, clock):
    out = tmp_path / "out"
    run = LiveRun(clock, "--out", str(out), cwd=tmp_path)
    if clock == "--realtime":
        run.wait_for_step(3)
    pids = started(run)  # lockstep: the children are starting, planning the open loop
    assert len(pids) == 5
    run.stop(sig)
    assert stopped_within(pids, 5.0) < 5.0
    assert run.finish(timeout_s=30) == code
    assert survivors(pids) == []
    record = record_of(out)
    runtime = record["runtime"]
    assert runtime["interrupted"] == signal.Signals(sig).name and runtime["complete"] is False
    assert runtime["failure"].startswith(f"interrupted by {signal.Signals(sig).name} at step")
    assert sorted(p["pid"] for p in record["processes"]) == sorted(pids)
    assert all(p["returncode"] is not None for p in record["processes"])
    if clock == "--realtime":  # the executed past up to the interruption is in the record
        assert min(len(a["outputs"]) for a in record["agents"].values()) >= 4


def test_a_killed_env_is_reported_and_restarted_and_the_record_stays_complete(tmp_path):
    out = tmp_path / "out"
    run = LiveRun("--out", str(out), cwd=tmp_path)
    run.wait_for_step(3)
    env = run.child("env")
    os.kill(env, signal.SIGKILL)
    assert run.finish() == 0, "\n".join(run.lines[-10:] + run.errors[-8:])
    assert f"env env (pid {env}) was killed by SIGKILL" in "\n".join(run.errors)
    record = record_of(out)
    (died,) = events(record, "process_died")
    assert died["role"] == "env" and died["why"] == "was killed by SIGKILL" and died["pid"] == env
    assert record["runtime"]["crashed"][0]["pid"] == env and died["step"] < record["runtime"]["steps"]
    (again,) = [e for e in events(record, "regions_changed") if e["cause"].startswith("env restarted at step")]
    assert again["step"] >= died["step"]
    assert record["runtime"]["complete"] and record["group"]["satisfied"]  # the executed past is all there
    assert all(a["satisfied"] for a in record["agents"].values())
    assert [p["role"] for p in record["processes"]].count("env") == 2


def test_a_killed_launcher_leaves_no_orphans(tmp_path):
    run = LiveRun("--out", str(tmp_path / "out"), cwd=tmp_path)
    pids = started(run)  # the children are up, planning the open loop
    assert len(pids) == 5
    run.stop(signal.SIGKILL)
    run.finish(timeout_s=10)
    assert stopped_within(pids, 5.0) < 5.0  # each child notices its parent is gone (deploy.lifeline)
    assert survivors(pids) == []


@pytest.mark.parametrize("sig, raised", [(signal.SIGTERM, SystemExit), (signal.SIGINT, KeyboardInterrupt)])
def test_a_signal_during_a_run_is_raised_at_a_safe_point_not_inside_a_lock(sig, raised):
    """The launcher's handlers only note the signal: a blocking ``queue.get`` it lands in ends normally, the
    next :meth:`Interrupts.check` raises it (once), and the previous handlers are back afterwards."""
    import queue

    from deploy.lifeline import Interrupts

    before = signal.getsignal(sig)
    with Interrupts() as interrupts:
        os.kill(os.getpid(), sig)
        with pytest.raises(queue.Empty):
            queue.Queue().get(timeout=0.2)  # where the launcher's watch loop waits
        with pytest.raises(raised) as stop:
            interrupts.check()
        interrupts.check()  # raised once only
    if raised is SystemExit:
        assert stop.value.code == 128 + sig
    assert signal.getsignal(sig) is before


class SignalInCall(CaptureTransport):
    """Sends ``sig`` to this process from inside ``declare_token``, as if it landed inside a zenoh call, and
    notes whether that call went on to its end."""

    def __init__(self, sig: int) -> None:
        super().__init__()
        self.sig = sig
        self.returned = False

    def declare_token(self, key):
        os.kill(os.getpid(), self.sig)
        handle = super().declare_token(key)
        self.returned = True
        return handle


def _process(role: str, transport: SignalInCall):
    from agent.core import AgentCore
    from agent.process import AgentProcess
    from env.process import EnvProcess
    from hub.process import HubProcess
    from spec.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path())
    if role == "agent":
        agent = scenario.agent_ids[0]
        return AgentProcess(transport, "sig", scenario, agent, AgentCore.from_scenario("sig", scenario, agent))
    return (HubProcess if role == "hub" else EnvProcess)(transport, "sig", scenario, start_timeout_s=30.0)


@pytest.mark.parametrize("role", ["agent", "hub", "env"])
@pytest.mark.parametrize("sig, raised", [(signal.SIGTERM, SystemExit), (signal.SIGINT, KeyboardInterrupt)])
def test_a_signal_landing_inside_a_process_call_is_raised_by_its_main_loop(role, sig, raised):
    """agent, hub and env note SIGTERM / SIGINT while they run: the call it lands in ends normally, the main
    loop raises it (``mtlplan`` then exits 143 / 130 with its one line); their handlers are back afterwards."""
    from deploy.lifeline import exit_on_sigterm

    transport = SignalInCall(sig)
    process = _process(role, transport)
    saved = signal.getsignal(signal.SIGTERM)
    exit_on_sigterm()  # as `mtlplan agent|hub|env` start: SIGTERM raises SystemExit(143) from the handler
    raising = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(raised) as stop:
            process.run()
        assert signal.getsignal(signal.SIGTERM) is raising
    finally:
        signal.signal(signal.SIGTERM, saved)
    assert transport.returned, "the signal was raised inside the call it landed in"
    if raised is SystemExit:
        assert stop.value.code == 128 + sig
