"""A default run is closed to local strangers: without the run folder's credential nothing gets in or out.

A real ``mtlplan run`` (secure by default) and a second local process that
knows the run's name and endpoint but not its credential: as a zenoh client it
cannot even open a session; as a peer it opens one, but hears nothing of the
run and what it publishes (a forged goal, forged wheel commands, an inject)
reaches nobody.  Then it joins with the user credential of ``connection.json``
(what inject, view and record hold): it hears the run and its queries are
answered, but the router refuses everything it publishes (forged regions,
controls, hub commands, states, plans, a liveliness token): nothing of it
reaches a process, not even to be dropped.  ``mtlplan inject`` with no flags,
from the same folder, finds the run and is applied; a bad one is refused with the environment's reason.
The run is the default scenario in real time, judged from its record.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from faults_live import DEFAULT, MTLPLAN, SCENARIOS, LiveRun, check_record, events

pytestmark = pytest.mark.slow

INTRUDER = textwrap.dedent('''
    import json, sys, time
    from pathlib import Path
    import numpy as np
    from deploy.rundir import read_run_info
    from spec.errors import MtlplanError
    from spec.geometry import Polytope
    from spec.keys import Keys
    from spec.messages import HubCommand, Replan, UpdateRegions
    from spec.scenario import load_scenario
    from spec.transport import ZenohTransport, build_config
    from spec.wire import Control, InjectCommand, RegionsUpdate, encode

    run, endpoint, scenario_path, folder = sys.argv[1:]
    keys, scenario = Keys(run), load_scenario(scenario_path)
    report = {}
    try:
        ZenohTransport(build_config(connect=[endpoint], mode="client", multicast_scouting=False),
                       patience_s=2.0).close()
        report["client_opened"] = True
    except MtlplanError as err:
        report["client_opened"], report["client_error"] = False, str(err)
    heard, alive = [], []
    with ZenohTransport(build_config(connect=[endpoint], mode="peer", multicast_scouting=False)) as peer:
        ours = set()
        peer.subscribe(keys.everything, lambda key, payload: None if payload in ours else heard.append(key))
        peer.subscribe_liveliness(keys.all_alive(), lambda key, up: alive.append(key))
        regions = dict(scenario.regions)
        regions["wp1"] = Polytope.box([8.0, -4.5], [9.0, -3.5])  # a forged goal
        forged = RegionsUpdate(1, 0.5, 7, regions, "forged")
        control = Control("1", 1, 0, (2.0, 0.0), ((3.0, 3.0),) * 10, 0.0)
        inject = InjectCommand("add", "forged", Polytope.box([0.0, 0.0], [1.0, 1.0]), "forged")
        ours |= {encode(forged), encode(control), encode(inject)}  # a peer hears its own puts: not news
        answers = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            peer.publish(keys.regions, encode(forged))
            peer.publish(keys.control("1"), encode(control))
            peer.publish(keys.env_cmd, encode(inject))
            answers += peer.query(keys.inject, 0.2, encode(inject))
            answers += peer.query(keys.everything, 0.2)
            time.sleep(0.05)
        report.update(heard=sorted(set(heard)), alive=sorted(set(alive)), answers=len(answers),
                      routers=len(list(peer.session.info.routers_zid())))
    # the insider: connection.json's user credential (what inject, view and record hold)
    forgeries = {
        keys.regions: encode(forged),
        keys.control("1"): encode(control),
        keys.hub_cmd("1"): encode(HubCommand(run, "1", 99, (UpdateRegions(regions), Replan(0)))),
    }
    garbage = [keys.state("1"), keys.plan("1"), keys.hub_status, keys.hub_event, *forgeries]
    heard_inside, answers_inside = set(), 0
    with ZenohTransport(read_run_info(Path(folder)).zenoh_config()) as insider:
        insider.subscribe(keys.all_states, lambda key, payload: heard_inside.add(key))
        insider.declare_token(keys.alive("agent", "9"))  # a forged member
        for _ in range(10):
            for key, payload in forgeries.items():
                insider.publish(key, payload)
            for key in garbage:
                insider.publish(key, b"not msgpack")
            answers_inside += len(insider.query(keys.regions, 0.5))
            time.sleep(0.1)
    report.update(heard_inside=sorted(heard_inside), answers_inside=answers_inside)
    print(json.dumps(report))
''')


def test_a_stranger_cannot_read_or_steer_a_default_run_and_inject_finds_it(tmp_path):
    scenario = SCENARIOS / "default.toml"
    # no scenario, no --out: the default, its folder under ./runs; continuous time (a --sampled plan may cut a corner
    # between samples: the executed verdict below holds only for continuous plans)
    run = LiveRun("--realtime", cwd=tmp_path)
    try:
        assert run.info is not None and run.info.secure
        folder = run.info.folder
        for name in ("connection.json", "process.json", "zenoh-users.txt"):
            assert (folder / name).stat().st_mode & 0o077 == 0, name  # the owner's only
        assert json.loads((folder / "connection.json").read_text())["run"] == run.run
        run.wait_for_step(2)
        intruder = subprocess.Popen([sys.executable, "-c", INTRUDER, run.run, run.endpoint, str(scenario),
                                     str(folder)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env={**os.environ, "PYTHONPATH": str(SCENARIOS.parent)})
        bad = subprocess.Popen([*MTLPLAN, "inject", "move", "wp9", "--to", "0", "0"], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # side by side
        injected = subprocess.run([*MTLPLAN, "inject", "add", "rock", "--box", "-1", "1", "-4.5", "-3.5"],
                                  cwd=tmp_path, capture_output=True, text=True, timeout=90, check=False)
        refused = subprocess.CompletedProcess(bad.args, 0, *bad.communicate(timeout=90))
        refused.returncode = bad.returncode
        out, err = intruder.communicate(timeout=90)
        assert intruder.returncode == 0, err[-2000:]
        report = json.loads(out.strip().splitlines()[-1])
        code = run.finish()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    assert not report["client_opened"], report
    assert report["routers"] == 0 and report["heard"] == [] and report["alive"] == [], report
    assert report["answers"] == 0, report
    assert report["answers_inside"] > 0 and report["heard_inside"], report  # the user credential reads the run
    assert injected.returncode == 0 and "applied: add rock" in injected.stdout, injected.stderr
    assert refused.returncode == 2 and "unknown region 'wp9'" in refused.stderr, refused.stderr
    assert code == 0, "\n".join(run.lines[-12:] + run.errors[-5:])
    record = check_record(folder)  # every spec and the group hold on the executed path, every process ended well
    assert record["runtime"]["clock"] == "realtime"
    assert record["runtime"]["wall_s"] >= DEFAULT.horizon * DEFAULT.dt
    assert record["sampled"] is False
    assert record["contacts"] == []
    # the scripted changes and the inject, nothing forged (on a loaded machine the inject may share the
    # update of a scripted change: one update, both causes)
    causes = [part for e in events(record, "regions_changed") for part in e["cause"].split("; ")]
    assert sorted(causes) == ["inject add rock", "scripted add block", "scripted move wp1"], causes
    (added,) = [e for e in events(record, "regions_changed") if "inject add rock" in e["cause"].split("; ")]
    assert added["step"] >= 2
    # nothing of the stranger or the insider's forgeries even arrived (a garbage payload or a token of an agent
    # the scenario does not have would count as dropped)
    assert record["runtime"]["dropped_messages"]["total"] == 0, record["runtime"]["dropped_messages"]
    assert not events(record, "agent_joined"), events(record, "agent_joined")
