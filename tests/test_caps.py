"""Cheap rejection: per-type caps from the scenario, checked before any per-number work; drop logs summarised."""
from __future__ import annotations

import logging
import time

import msgpack
import numpy as np
import pytest

from spec.admission import receive
from spec.caps import MAX_LIVE_REGIONS, face_cap, limits_for, region_cap
from spec.errors import WireError
from spec.geometry import Polytope
from spec.health import DropSummary
from spec.keys import Keys
from spec.messages import HubCommand, PlanReport, Replan
from spec.scenario import default_scenario_path, load_scenario
from spec.wire import MAX_PAYLOAD_BYTES, AgentState, Control, HubStatus, RegionsUpdate, encode


SCENARIO = load_scenario(default_scenario_path().parent / "reach3.toml")
KEYS = Keys("caps")


def hostile_regions_update(size: int = MAX_PAYLOAD_BYTES - 1024) -> bytes:
    """The issue's attack: a RegionsUpdate of 20 lists of zeros, just under the 4 MiB wire limit."""
    per_list = (size // 20 - 64) // 1  # one byte per positive fixint 0
    body = {"step": 1, "time": 0.5, "revision": 1, "cause": "x",
            "regions": {f"r{i}": {"A": [0] * per_list, "b": [0]} for i in range(20)}}
    payload = msgpack.packb({"v": 1, "type": "RegionsUpdate", "body": body})
    assert len(payload) <= MAX_PAYLOAD_BYTES
    return payload


def fastest(payload: bytes, cls: type, rounds: int = 50) -> float:
    """The best of ``rounds`` rejections, in seconds (the best is the one the machine's load did not slow)."""
    best = float("inf")
    for _ in range(rounds):
        started = time.perf_counter()
        with pytest.raises(WireError):
            receive(payload, cls, SCENARIO, KEYS)
        best = min(best, time.perf_counter() - started)
    return best


def test_a_hostile_four_megabyte_regions_update_is_rejected_at_once():
    payload = hostile_regions_update()
    assert len(payload) > 3_900_000
    with pytest.raises(WireError, match="cap for a RegionsUpdate"):
        receive(payload, RegionsUpdate, SCENARIO, KEYS)
    assert fastest(payload, RegionsUpdate) < 0.05  # generous: it takes some microseconds


def test_an_oversized_container_under_the_byte_cap_is_rejected_while_unpacking():
    cap = limits_for("RegionsUpdate", SCENARIO)
    long_list = msgpack.packb({"v": 1, "type": "RegionsUpdate",
                               "body": {"regions": {"r": {"A": [0] * (cap.max_items + 1), "b": [0]}}}})
    assert len(long_list) < cap.max_bytes
    with pytest.raises(WireError, match="max_array_len"):
        receive(long_list, RegionsUpdate, SCENARIO, KEYS)
    assert fastest(long_list, RegionsUpdate) < 0.05


def test_every_honest_message_fits_its_caps():
    h = SCENARIO.horizon
    d = SCENARIO.dynamics
    many = {f"live{i}": Polytope.box([i * 0.1, 0.0], [i * 0.1 + 0.05, 0.05]) for i in range(MAX_LIVE_REGIONS)}
    regions = {**SCENARIO.regions, **many}
    assert len(regions) <= region_cap(SCENARIO) and face_cap(SCENARIO) >= 64
    states = np.zeros((h + 1, d.A.shape[0]))
    report = PlanReport("caps", "1", 3, 0, "feasible", states @ d.C.T, states, np.zeros((h, d.B.shape[1])),
                        0.1, 1.0, tuple(range(h + 1)), "x" * 2000, constraints=tuple("l" * 200 for _ in range(h)))
    honest = [
        (RegionsUpdate(1, 0.5, 2, regions, "inject add live31; " * 50), RegionsUpdate),
        (AgentState("1", 3, 1.5, (0.0, 0.0, 0.0), 1.0, 2, tuple(regions)), AgentState),
        (Control("1", 3, 3, (0.1, 0.2), ((1.0, 1.0),) * 10, 0.01), Control),
        (HubStatus(3, 0.1, {"wp1": "1", "wp2": "2"}, 3, True, "satisfied"), HubStatus),
        (report, PlanReport),
        (HubCommand("caps", "1", 4, (Replan(3, states[:4], 0.3),)), HubCommand),
    ]
    for message, cls in honest:
        payload = encode(message)
        assert len(payload) < limits_for(cls.__name__, SCENARIO).max_bytes, cls.__name__
        receive(payload, cls, SCENARIO, KEYS, None)  # no WireError


def test_too_many_regions_or_faces_do_not_fit_the_run():
    too_many = {f"r{i}": Polytope.box([0.0, 0.0], [0.1, 0.1]) for i in range(region_cap(SCENARIO) + 1)}
    with pytest.raises(WireError, match="at most"):
        receive(encode(RegionsUpdate(1, 0.5, 1, too_many, "x")), RegionsUpdate, SCENARIO, KEYS)


def test_drop_lines_become_one_summary_per_second_with_counts_by_reason(caplog):
    now = [0.0]
    summary = DropSummary(period_s=1.0, clock=lambda: now[0])
    log = logging.getLogger("mtlplan.test.drops")
    log.addFilter(summary)
    try:
        with caplog.at_level(logging.WARNING, logger="mtlplan.test.drops"):
            for i in range(1000):
                now[0] = i * 0.002  # 1000 drops in 2 s
                log.warning("dropped message on %s: %s", "key", WireError(f"payload of {i} bytes exceeds 7"))
                if i % 3 == 0:
                    log.warning("dropped message on %s: %s", "key", WireError("payload is not valid msgpack"))
            log.warning("an unrelated warning")
            summary.flush(log)
    finally:
        log.removeFilter(summary)
    lines = [r.getMessage() for r in caplog.records]
    assert "an unrelated warning" in lines
    summaries = [line for line in lines if line.startswith("dropped")]
    assert 2 <= len(summaries) <= 4, summaries  # one per second of drops, plus the flush
    counted = 0
    for line in summaries:
        for part in line.split(": ", 1)[1].split("; "):
            counted += int(part.split(" x ")[0])
    assert counted == 1000 + 334
    assert any("x payload of N bytes exceeds N" in line and "x payload is not valid msgpack" in line
               for line in summaries)


def test_log_drop_counts_without_a_record_per_drop_and_logs_the_summary_when_due():
    import spec.health as health

    class Records(logging.Handler):
        def __init__(self) -> None:
            super().__init__()
            self.made: list[logging.LogRecord] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.made.append(record)

    handler = Records()
    log = logging.getLogger("mtlplan.test.log_drop")
    log.addHandler(handler)
    made = []
    original = log.makeRecord
    log.makeRecord = lambda *a, **k: made.append(1) or original(*a, **k)  # type: ignore[method-assign]
    summary = health.summarise_drops([handler])
    try:
        now = [0.0]
        summary.clock = lambda: now[0]
        for i in range(500):
            now[0] = i * 0.004  # 500 drops in 2 s
            health.log_drop(log, "dropped message on %s: %s", "key", WireError(f"step {i} outside 0..40"))
        summary.flush(log)
    finally:
        health._ACTIVE.remove(summary)
        log.removeHandler(handler)
    lines = [r.getMessage() for r in handler.made]
    assert len(made) == len(lines) <= 4  # records only for the summary lines, not per drop
    assert sum(int(line.split("dropped ")[1].split(" ")[0]) for line in lines) == 500
    assert all("x step N outside N..N" in line for line in lines)
