"""``mtlplan record``'s machinery: join a run from any host, learn it from the run itself, record it.

A fleet started host by host (``deploy/FLEET.md``) has no launcher to write
``record.json``.  :class:`JoinedRecorder` opens one more client session on the
run and

1. learns the scenario from the run: the env answers ``env/scenario`` with its
   scenario text and clock (:class:`spec.wire.ScenarioText`); the text is parsed
   and checked by the scenario loader and written to ``OUT/scenario.toml``, so
   that the folder alone tells what ran (``python -m deploy.record_check``);
2. attaches a :class:`deploy.record.Recorder` (the launcher's) and catches up on
   what the run's processes still hold: the regions in force, the latest hub
   status, each agent's latest plan and state;
3. prints the same progress lines as ``mtlplan run`` and polls every
   process's counts, until every agent's state of step H has arrived or the env
   has sent its final counts and left (the run's end), then waits a little for
   the processes' final counts; an env that goes without them and does not come
   back, or SIGINT / SIGTERM, ends it early with what it has;
4. writes ``OUT/record.json`` (the launcher's fields) and ``OUT/paths.png``.

It cannot see what it did not receive: joined late, the steps before the first
state it got are absent (``null``), and ``runtime.joined`` says from which step
the record holds data.  The processes are known by their own reports (role, id,
pid, peak RSS, dropped messages; no host, no log), and an exit code only as far
as the wire shows it: ``returncode`` 0 for a process that sent its final counts
(which a process does only on its way to a normal exit) and then left, None for
one lost without them or still running when the record ended.
"""
from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.journal import JOURNAL_FILE
from deploy.lifeline import Interrupts, signal_name
from deploy.record import Recorder
from spec.admission import admitted
from spec.errors import MtlplanError, ScenarioError, WireError
from spec.health import peak_rss_kib
from spec.keys import ROOT, VERSION_CHUNK, Keys, parse_key
from spec.scenario import Scenario, parse_scenario
from spec.transport import Transport
from spec.wire import RegionsUpdate, ScenarioText, decode

log = logging.getLogger("mtlplan.record")

#: seconds between two queries of every process's counts (as the launcher)
STATS_POLL_S = 1.0
#: after the last step, wait at most this long for every process's final counts and departure
FAREWELL_WAIT_S = 10.0
#: an env whose token went away is waited for this long (it may be restarted by hand) before the record ends
ENV_RETURN_S = 30.0
#: how often the scenario query is repeated while waiting for the env
ASK_EVERY_S = 1.0


@dataclass
class Sighting:
    """A process of the run as the wire shows it: its token's comings and goings (by role and id)."""

    alive: bool
    since: float
    gone_at_step: int | None = None


@dataclass
class JoinedRecorder:
    """Records the run ``keys.run`` over ``transport`` into ``out``; :meth:`run` returns the record."""

    transport: Transport
    keys: Keys
    out: Path
    timeout_s: float = 60.0
    say: Callable[[str], None] = print
    sightings: dict[tuple[str, str], Sighting] = field(default_factory=dict)
    runs_seen: set[str] = field(default_factory=set)
    regions_at_join: RegionsUpdate | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)
    interrupts: Interrupts = field(default_factory=Interrupts)  # Ctrl-C / SIGTERM, raised at safe points

    def _on_any_alive(self, key: str, alive: bool) -> None:
        """Liveliness of every run on this router: which runs exist (for "unknown run"), who is in ours."""
        try:
            parsed = parse_key(key)
        except WireError:
            return
        with self._lock:
            self.runs_seen.add(parsed.run)
            if parsed.run == self.keys.run and parsed.role and parsed.ident:
                self.sightings[(parsed.role, parsed.ident)] = Sighting(alive, time.monotonic())

    def learn_scenario(self) -> tuple[Scenario, ScenarioText]:
        """Ask the env for the scenario until it answers or ``timeout_s`` passes (then say who is there)."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            self.interrupts.check()
            for _key, payload in self.transport.query(self.keys.scenario, timeout_s=ASK_EVERY_S):
                try:
                    answer = decode(payload, ScenarioText)
                    return parse_scenario(answer.text, answer.source), answer
                except WireError as err:
                    raise MtlplanError(f"record: the env of run {self.keys.run!r} answered with a malformed "
                                       f"scenario: {err}") from None
                except ScenarioError as err:
                    raise MtlplanError(f"record: the scenario the env of run {self.keys.run!r} runs does not "
                                       f"load here: {err}") from None
            if time.monotonic() >= deadline:
                raise MtlplanError(self._nobody_answered())
            time.sleep(0.2)

    def _nobody_answered(self) -> str:
        with self._lock:
            present = sorted(f"{role} {ident}" if role == "agent" else role
                             for (role, ident), seen in self.sightings.items() if seen.alive)
            others = sorted(self.runs_seen - {self.keys.run})
        waited = (f"record: waited {self.timeout_s:g} s for the env of run {self.keys.run!r} to answer on "
                  f"{self.keys.scenario}")
        if present:
            return f"{waited}; alive in the run: {', '.join(present)}, but no env answered (is it started?)"
        if others:
            return (f"{waited}; no process of run {self.keys.run!r} is alive: unknown run? runs alive here: "
                    f"{', '.join(others[:10])}")
        return (f"{waited}; nothing of any run answered (is the router reachable with these connection flags, "
                "and is the run started?)")

    def run(self) -> dict[str, Any]:
        with self.interrupts:
            return self._record()

    def _record(self) -> dict[str, Any]:
        started = time.monotonic()
        self.transport.subscribe_liveliness(f"{ROOT}/{VERSION_CHUNK}/*/alive/**", self._on_any_alive, history=True)
        scenario, answer = self.learn_scenario()
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "scenario.toml").write_text(answer.text, encoding="utf-8")
        recorder = Recorder(self.keys, scenario, self.out / JOURNAL_FILE)
        recorder.attach(self.transport)
        failure, interrupted = None, None
        try:
            self._catch_up(recorder)
            self.say(f"record {self.keys.run}: {len(scenario.agents)} agents, H={scenario.horizon}, "
                     f"dt={scenario.dt:g}s, {answer.clock}; scenario {answer.source} (from the env); "
                     f"writing {self.out}")
            joined_step = recorder.latest_step()
            if joined_step > 0:
                self.say(f"  joined at step {joined_step}: steps 0..{joined_step - 1} happened before, they are "
                         "absent from the record")
            failure = self._watch(recorder, scenario)
        except (KeyboardInterrupt, SystemExit) as stop:  # Ctrl-C / SIGTERM: write what there is
            interrupted = stop  # further signals are only noted: the writing is not cut short
            failure = f"interrupted by {signal_name(stop)} at step {recorder.latest_step()}"
            self.say(f"record: {failure}: writing what was recorded so far")
        self._poll_stats(recorder)
        self._regions_before_the_join(recorder)
        record = recorder.build(self._processes(recorder), self._runtime(recorder, scenario, answer, started,
                                                                            failure, interrupted))
        recorder.close()
        (self.out / "record.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
        from deploy.plot import plot_record  # matplotlib only at the end

        plot_record(record, self.out / "paths.png")
        if interrupted is not None:
            self.say(f"record: {failure}: wrote what was recorded so far (a partial record) to "
                     f"{self.out / 'record.json'} and {self.out / 'paths.png'}")
            raise interrupted
        if failure:
            raise MtlplanError(f"record: {failure}; wrote what was recorded to {self.out / 'record.json'}")
        return record

    def _catch_up(self, recorder: Recorder) -> None:
        """What the processes still hold: the latest hub status, each agent's plan and state, and the regions
        in force (kept aside: see :meth:`_regions_before_the_join`)."""
        for key_expr in (self.keys.hub_status, self.keys.all_plans, self.keys.all_states):
            for key, payload in self.transport.query(key_expr, timeout_s=2.0):
                recorder._on_sample(key, payload)
        for _key, payload in self.transport.query(self.keys.regions, timeout_s=2.0):
            try:
                self.regions_at_join = admitted(payload, RegionsUpdate, recorder.scenario, self.keys.run)
            except WireError as err:
                with recorder.lock:
                    recorder.malformed += 1
                log.warning("record dropped the env's regions answer: %s", err)

    def _regions_before_the_join(self, recorder: Recorder) -> None:
        """The regions history starts at step 0: before the first update received come the regions in force
        when it joined (asked of the env; not news, so no event), and before those the scenario's own (the
        env starts with them).  Changes between step 0 and the join that it did not see stay unknown."""
        at_join = self.regions_at_join
        with recorder.lock:
            history = recorder.regions_history
            if at_join is not None and not any(step == at_join.step for step, _ in history) and (
                    not history or history[0][0] >= at_join.step):
                history.insert(0, (at_join.step, dict(at_join.regions)))
            if not history or history[0][0] > 0:
                history.insert(0, (0, dict(recorder.scenario.regions)))

    def _watch(self, recorder: Recorder, scenario: Scenario) -> str | None:
        """Progress lines until the run ends (None) or the env left for good (the reason)."""
        next_poll = time.monotonic()
        horizon = scenario.horizon
        while True:
            self.interrupts.check()
            recorder.say_progress(self.say)
            if time.monotonic() >= next_poll:
                self._poll_stats(recorder)
                next_poll = time.monotonic() + STATS_POLL_S
            if horizon in recorder.step_done_at:
                self._await_farewells(recorder)
                return None
            with self._lock, recorder.lock:
                env = self.sightings.get(("env", "env"))
                env_done = ("env", "env") in recorder.finished  # its final counts: it ended the run
            if env is not None and not env.alive and env_done:  # the end, though a last state went missing here
                self._await_farewells(recorder)
                return None
            if env is not None and not env.alive and time.monotonic() - env.since > ENV_RETURN_S:
                return (f"the env left at step {recorder.latest_step()} and did not come back within "
                        f"{ENV_RETURN_S:g} s; the run did not reach step {horizon}")

    def _await_farewells(self, recorder: Recorder) -> None:
        """After the last step: until every process seen alive has sent its final counts and left."""
        deadline = time.monotonic() + FAREWELL_WAIT_S
        while time.monotonic() < deadline:
            self.interrupts.check()
            with self._lock, recorder.lock:
                pending = [who for who, seen in self.sightings.items()
                           if who[0] in ("agent", "hub", "env") and (seen.alive or who not in recorder.finished)]
            if not pending:
                return
            self._poll_stats(recorder)
            time.sleep(0.2)

    def _poll_stats(self, recorder: Recorder) -> None:
        for key, payload in self.transport.query(self.keys.all_stats, timeout_s=0.5):
            recorder._on_sample(key, payload)

    def _processes(self, recorder: Recorder) -> list[dict[str, Any]]:
        """One entry per process that reported counts (role, id, pid), then those only seen by their token."""
        with self._lock, recorder.lock:
            reports = sorted(recorder.stats.values(), key=lambda s: (s.role, s.ident, s.pid))
            sightings = dict(self.sightings)
        out = []
        newest = {(s.role, s.ident): s.pid for s in reports}  # a restarted process: the latest pid is the live one
        for stats in reports:
            seen = sightings.get((stats.role, stats.ident))
            gone = (seen is not None and not seen.alive) or newest[(stats.role, stats.ident)] != stats.pid
            ended = stats.final and gone
            out.append({"role": stats.role, "id": stats.ident, "pid": stats.pid, "host": None,
                        "returncode": 0 if ended else None, "log": None, "max_rss_mb": None,
                        "seen_end": ("sent its final counts and left" if ended else "lost: no final counts" if gone
                                     else "still running when the record ended")})
        reported = {(s.role, s.ident) for s in reports}
        for (role, ident), seen in sorted(sightings.items()):
            if role in ("agent", "hub", "env") and (role, ident) not in reported:
                out.append({"role": role, "id": ident, "pid": None, "host": None, "returncode": None, "log": None,
                            "max_rss_mb": None, "seen_end": "never reported its counts" + (
                                "" if seen.alive else "; its token went away")})
        return out

    def _runtime(self, recorder: Recorder, scenario: Scenario, answer: ScenarioText, started: float,
                 failure: str | None, interrupted: BaseException | None) -> dict[str, Any]:
        with recorder.lock:
            firsts = [min(log_.states) for log_ in recorder.agents.values() if log_.states]
            lost = [e for e in recorder.events if e["kind"] in ("agent_lost", "hub_lost", "env_lost")]
        first = min(firsts) if len(firsts) == len(scenario.agents) else None
        missed = "nothing" if first == 0 else (
            "every step: no state arrived" if first is None else
            f"steps 0..{first - 1} happened before it joined: their states, inputs, plans, latencies and events "
            "are absent (null), not reconstructed; counts (replans, hub rounds) cover what it saw")
        return {"clock": answer.clock, "run": self.keys.run, "wall_s": time.monotonic() - started,
                "steps": scenario.horizon, "startup_s": None, "agents": len(scenario.agents),
                "failure": failure, "interrupted": None if interrupted is None else signal_name(interrupted),
                "crashed": [{"role": e["kind"].split("_")[0], "id": e.get("agent", e["kind"].split("_")[0]),
                             "step": e["step"], "why": "its liveliness token went away without its final counts"}
                            for e in lost],
                "launcher_max_rss_mb": round((peak_rss_kib() or 0) / 1024, 1),
                "joined": {"by": "mtlplan record", "host": socket.gethostname(), "recorded_from_step": first,
                           "missed": missed, "scenario_source": answer.source}}
