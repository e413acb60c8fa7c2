"""The MTL language: parser, errors, positive normal form, discretisation."""
import math
import re

import numpy as np
import pytest

from spec.errors import FormulaError, FormulaSyntaxError, UnknownNameError
from spec.mtl import (
    Always,
    And,
    Const,
    Eventually,
    Interval,
    Literal,
    Not,
    Or,
    Prop,
    Until,
    compile_spec,
    discretize,
    horizon_steps,
    literals,
    parse,
    pnf,
    props,
    to_text,
)


def test_precedence_and_sugar():
    f = parse("G !unsafe & G[8.5,10] goal")
    assert f == And((Always(Not(Prop("unsafe"))), Always(Prop("goal"), Interval(8.5, 10))))
    assert parse("always not a and eventually b or c") == parse("(G !a & F b) | c")
    assert parse("□ ¬a ∧ ◇ b ∨ c") == parse("(G !a & F b) | c")
    assert parse("a U[0,2] b & c") == And((Until(Prop("a"), Prop("b"), Interval(0, 2)), Prop("c")))
    assert parse("a -> b -> c") == parse("a -> (b -> c)")
    assert parse("p@3 & q@r2") == And((Prop("p", "3"), Prop("q", "r2")))
    assert parse("true | false") == Or((Const(True), Const(False)))


def test_to_text_round_trips():
    for text in ["G !unsafe & G[8.5,10] goal", "F[0,10] (wp1 & F[1,4] wp2)",
                 "(!wp1 & !wp2) U[0,20] G[0,1] (wp1 & wp2)", "a -> (b | c@2)"]:
        assert parse(to_text(parse(text))) == parse(text)


@pytest.mark.parametrize("text, column, words", [
    ("a &", 4, "expected a proposition"),
    ("(a | b", 7, "expected ')'"),
    ("G[0,1 a", 7, "expected ']'"),
    ("G[1,0] a", 2, "upper bound is below"),
    ("a $ b", 3, "unexpected character"),
    ("a b", 3, "expected an operator"),
    ("p@", 3, "agent id"),
    ("F[a,2] b", 3, "lower bound"),
    ("", 1, "empty formula"),
    ("a U", 4, "expected a proposition"),
])
def test_syntax_errors_point_at_the_problem(text, column, words):
    with pytest.raises(FormulaSyntaxError) as info:
        parse(text)
    err = info.value
    assert err.column == column and err.line == 1
    assert words in str(err)
    caret_line = str(err).splitlines()[-1]
    assert caret_line.index("^") - 2 == column - 1


def test_syntax_error_on_second_line():
    with pytest.raises(FormulaSyntaxError) as info:
        parse("G !unsafe &\n  F[0,1] )")
    assert (info.value.line, info.value.column) == (2, 10)


def test_pnf_pushes_negation_to_propositions():
    a, b, c = (Literal(Prop(name)) for name in "abc")
    not_a, not_b = Literal(Prop("a"), negated=True), Literal(Prop("b"), negated=True)
    assert pnf(parse("!(a & G[0,1] b)")) == Or((not_a, Eventually(not_b, Interval(0, 1))))
    assert pnf(parse("!!a")) == a
    assert pnf(parse("a -> b")) == Or((not_a, b))
    assert pnf(parse("!F (a | !b)")) == Always(And((not_a, b)))
    assert pnf(parse("a & true & (b & c)")) == And((a, b, c))
    assert pnf(pnf(parse("!F (a | !b)"))) == pnf(parse("!F (a | !b)"))  # a PNF formula is its own PNF
    assert literals(pnf(parse("a U[0,2] !(b | F c)"))) == [a, not_b, Literal(Prop("c"), negated=True)]
    for text in ("!(a & G[0,1] b)", "!F (a | !b@2)", "(!a & !b) U[0,3] G[1,2] (a & b)"):  # the text survives PNF
        assert to_text(pnf(parse(text))) == to_text(pnf(parse(to_text(pnf(parse(text))))))
    assert to_text(pnf(parse("!F (a | !b@2)"))) == "G (!a & b@2)"
    assert pnf(parse("a | true")) == Const(True)
    assert pnf(parse("G false")) == Const(False)


def test_negated_until_has_no_pnf():
    with pytest.raises(FormulaError, match="negation of an Until"):
        pnf(parse("!(a U b)"))


def test_discretize_and_horizon():
    f = discretize(pnf(parse("F[0,10] (wp1 & F[1,4] wp2)")), 0.5)
    assert f.interval == Interval(0, 20) and f.arg.args[1].interval == Interval(2, 8)
    assert horizon_steps(f) == 28
    assert discretize(parse("G a"), 0.5).interval.hi == math.inf
    with pytest.raises(FormulaError, match=re.escape("not a multiple of dt = 0.5 s")):
        discretize(parse("F[0,0.3] goal"), 0.5)


def test_unknown_names_suggest_the_closest():
    with pytest.raises(UnknownNameError, match="did you mean 'goal'") as info:
        compile_spec("G !unsafe & F gaol", 0.5, ["unsafe", "goal"], source="s.toml")
    assert "s.toml:1:15" in str(info.value)
    with pytest.raises(UnknownNameError, match="unknown agent '7'"):
        compile_spec("F wp1@7", 0.5, ["wp1"], agents=["1", "2"])
    with pytest.raises(FormulaError, match="own spec always speaks of itself"):
        compile_spec("F wp1@1", 0.5, ["wp1"])


def test_the_visitor_base_dispatches_by_node_class_and_refuses_what_it_does_not_handle():
    from spec.mtl.ast import Transformer, Visitor, children
    from spec.semantics.engine import ReachAvoidUntil

    class Depth(Visitor[int]):
        def visit_Prop(self, node):
            return 1

        def generic_visit(self, node):
            return 1 + max((self.visit(c) for c in children(node)), default=0)

    class OnlyProps(Visitor[str]):
        def visit_Prop(self, node):
            return node.name

    tree = parse("G (a & F[0,2] (b | !c))")
    assert Depth().visit(tree) == 6  # G, &, F, |, !, c
    with pytest.raises(TypeError, match="OnlyProps does not handle Always nodes"):
        OnlyProps().visit(tree)
    until = ReachAvoidUntil(Not(Prop("a")), Prop("b"))
    rebuilt = Transformer().visit(until)  # a subclass of Until is visited as an Until and keeps its class
    assert type(rebuilt) is ReachAvoidUntil and rebuilt == until


def test_pnf_consumers_refuse_a_formula_not_in_pnf_and_read_its_literals():
    from spec.mtl.ast import PnfTransformer
    from spec.semantics.engine import root_value

    tree = parse("G (a -> F[0,2] !b@1)")
    with pytest.raises(TypeError, match=r"PnfTransformer: 'a -> F\[0,2\] !b@1' is not in positive normal form"):
        PnfTransformer().visit(tree)
    with pytest.raises(TypeError, match="Semantics does not handle Implies nodes"):
        root_value(tree, 3, lambda prop, negated: np.zeros(3))
    assert literals(tree) == [] and [p.name for p in props(tree)] == ["a", "b"]
    normal = pnf(tree)
    assert PnfTransformer().visit(normal) == normal
    assert literals(normal) == [Literal(Prop("a"), True), Literal(Prop("b", "1"), True)]
    assert props(normal) == [Prop("a"), Prop("b", "1")]
    values = {("a", True): np.array([1.0, -2.0, 3.0]), ("b", True): np.array([-5.0, -4.0, -6.0])}
    # G (!a | F[0,2] !b@1): min over t of max(!a(t), max !b@1(t..2)) = min(1, -2, 3) = -2
    assert root_value(normal, 3, lambda prop, negated: values[prop.name, negated]) == -2.0
