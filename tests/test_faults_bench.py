"""bench faults' verdict on a Type II task after a kill: could the agents left still have made it at all?"""
from __future__ import annotations

from pathlib import Path

from deploy.bench_faults import Fault, reach_verdict
from spec.scenario import load_scenario

FAULTS6 = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "faults6.toml")


def _record(step: int, where: dict[str, tuple[float, float]]) -> dict:
    """A record whose agents stand at rest at ``where`` at ``step`` (nothing known before)."""
    return {"agents": {a: {"states": [None] * step + [[x, y, 0.0, 0.0]]} for a, (x, y) in where.items()}}


def test_a_kill_that_leaves_time_is_not_called_impossible_and_names_a_witness():
    # wp1, wp2, wp3 within 14 s; at 2 s three robots stand next to them, a fourth is killed
    where = {"1": (-4.0, 2.0), "2": (0.0, -2.0), "3": (4.0, -0.5), "4": (-8.0, 0.0)}
    verdict = reach_verdict(_record(4, where), FAULTS6, Fault("4", 4, None, killed_at=0.0, killed_step=4))
    assert verdict is not None and verdict.startswith("not ruled out by the kill at 2 s")
    assert "wp1 1, wp2 2, wp3 3" in verdict and "the deadline is 14 s" in verdict


def test_a_kill_too_late_for_the_robots_left_is_called_impossible():
    # at 13 s the only robot near wp3 is killed; the others are 12 m away: no way in by 14 s
    where = {"1": (-4.0, 3.5), "2": (0.0, -3.5), "3": (4.0, 1.0), "4": (-8.0, 0.0)}
    verdict = reach_verdict(_record(26, where), FAULTS6, Fault("3", 26, None, killed_at=0.0, killed_step=26))
    assert verdict == ("impossible after the kill at 13 s: no 3 of the agents left can be in wp1, wp2, wp3 by 14 s "
                       "(a lower bound that ignores obstacles)")


def test_no_verdict_for_a_hub_kill():
    where = {"1": (-4.0, 3.5)}
    assert reach_verdict(_record(3, where), FAULTS6, Fault("hub", 3, None, killed_at=0.0, killed_step=3)) is None


def test_a_run_whose_group_task_was_out_of_reach_after_a_kill_is_not_satisfied_nor_a_runtime_failure():
    from deploy.bench_faults import _verdict

    def record(group_met: bool, agent_met: bool = True) -> dict:
        return {"runtime": {"complete": True}, "group": {"satisfied": group_met},
                "agents": {"1": {"satisfied": agent_met}, "3": {"satisfied": False}}}

    late = Fault("3", 26, None, killed_at=0.0, killed_step=26, verdict="impossible after the kill at 13 s: ...")
    early = Fault("3", 4, None, killed_at=0.0, killed_step=4, verdict="not ruled out by the kill at 2 s: ...")
    assert _verdict(record(True), None, {"3"}, [early]) == "satisfied"  # the dead agent's own spec is not judged
    assert _verdict(record(False), None, {"3"}, [late]) == "out of reach"
    assert _verdict(record(False), None, {"3"}, [early]) == "unsatisfied"
    assert _verdict(record(False, agent_met=False), None, {"3"}, [late]) == "unsatisfied"  # a survivor failed
    assert _verdict(record(True), "the run timed out", {"3"}, [early]) == "unsatisfied"
