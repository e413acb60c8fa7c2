"""Recognising Type I group specs and the Type II templates."""
import pytest

from spec.errors import FormulaError
from spec.mtl import Interval, compile_spec
from spec.templates import Combination, Reachability, ReachAvoid, Sequencing, TypeI, classify_group, describe_group

REGIONS = ["wp1", "wp2", "wp3", "goal", "unsafe"]
AGENTS = [str(i) for i in range(1, 7)]


def classify(text):
    return classify_group(compile_spec(text, 0.5, REGIONS, AGENTS))


def test_the_three_reference_templates():
    assert classify("F[0,19] G[0,1] (wp1 & wp2)") == Reachability(("wp1", "wp2"), Interval(0, 38), Interval(0, 2))
    assert classify("(!wp1 & !wp2) U[0,20] G[0,1] (wp1 & wp2)") == ReachAvoid(
        ("wp1", "wp2"), Interval(0, 40), Interval(0, 2))
    assert classify("F[0,10] (wp1 & F[1,4] wp2)") == Sequencing(("wp1", "wp2"), (Interval(0, 20), Interval(2, 8)))


def test_single_proposition_and_combinations():
    assert classify("F[0,5] wp3") == Reachability(("wp3",), Interval(0, 10), Interval(0, 0))
    task = classify("F[0,5] wp3 | F[0,19] G[0,1] (wp1 & wp2)")
    assert isinstance(task, Combination) and not task.conjunctive and len(task.parts) == 2
    assert classify("F[0,10] (wp1 & F[1,4] (wp2 & F[0,2] wp3))").props == ("wp1", "wp2", "wp3")


def test_type_one():
    task = classify("F[0,10]((wp1@1 & wp1@2 & wp1@3) & F[5,10](wp2@4 & wp2@5 & wp2@6))")
    assert task == TypeI(("1", "2", "3", "4", "5", "6"))
    assert describe_group(compile_spec("F wp1@2 & F wp2@1", 0.5, REGIONS, AGENTS)) == "Type I (agents 1, 2)"


@pytest.mark.parametrize("text, words", [
    ("G wp1", "fits no Type II template"),
    ("(!wp1) U[0,5] G[0,1] (wp1 & wp2)", "fits no Type II template"),   # avoid set differs from reach set
    ("F wp1@1 & F wp2", "mixes propositions with agents"),
    ("true", "constant"),
])
def test_unrecognised_group_specs_are_explained(text, words):
    with pytest.raises(FormulaError, match=words) as info:
        classify(text)
    if "template" in words:
        assert "reach-avoid" in str(info.value) and "sequencing" in str(info.value)
