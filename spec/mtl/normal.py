"""Positive normal form, discretisation and name checks.

PNF: negation only directly over propositions, via De Morgan and the dualities
``!G[I] a = F[I] !a`` and ``!F[I] a = G[I] !a``; ``a -> b`` becomes ``!a | b``.
``!(a U b)`` has no form in this grammar and is an error. Every leaf of the
result is a :class:`spec.mtl.ast.Literal` (``p`` or ``!p``).
"""
from __future__ import annotations

import math
from collections.abc import Iterable

from spec.errors import FormulaError, FormulaSyntaxError, UnknownNameError
from spec.mtl.ast import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Literal,
    Not,
    Or,
    Prop,
    Transformer,
    Until,
    Visitor,
    children,
    props,
    to_text,
)
from spec.mtl.parser import parse


def pnf(node: Formula) -> Formula:
    """Positive normal form of ``node``, with constants folded and nested ``&``/``|`` flattened."""
    return _Pnf().visit(node, False)


class _Pnf(Visitor[Formula]):
    """``visit(node, negate)``: the PNF of ``node``, or of ``!node`` when ``negate``."""

    def visit_Const(self, node: Const, negate: bool) -> Formula:
        return Const(node.value != negate, node.span)

    def visit_Prop(self, node: Prop, negate: bool) -> Formula:
        return Literal(node, negate, node.span)

    def visit_Literal(self, node: Literal, negate: bool) -> Formula:
        return Literal(node.prop, node.negated != negate, node.span)

    def visit_Not(self, node: Not, negate: bool) -> Formula:
        return self.visit(node.arg, not negate)

    def visit_Implies(self, node: Implies, negate: bool) -> Formula:
        return self.visit(Or((Not(node.lhs), node.rhs), node.span), negate)

    def visit_And(self, node: And | Or, negate: bool) -> Formula:
        conjunctive = isinstance(node, And) != negate
        return _junction([self.visit(a, negate) for a in node.args], conjunctive, node.span)

    visit_Or = visit_And

    def visit_Always(self, node: Always | Eventually, negate: bool) -> Formula:
        arg = self.visit(node.arg, negate)
        if isinstance(arg, Const):
            return arg
        universal = isinstance(node, Always) != negate
        return (Always if universal else Eventually)(arg, node.interval, node.span)

    visit_Eventually = visit_Always

    def visit_Until(self, node: Until, negate: bool) -> Formula:
        if negate:
            raise FormulaError(
                f"'!({to_text(node)})': the negation of an Until has no positive normal form in this grammar"
            )
        return Until(self.visit(node.lhs, False), self.visit(node.rhs, False), node.interval, node.span)


def _junction(args: list[Formula], conjunctive: bool, span: tuple[int, int]) -> Formula:
    """Flatten, drop neutral constants, short-circuit absorbing ones."""
    kind = And if conjunctive else Or
    flat: list[Formula] = []
    for arg in args:
        if isinstance(arg, Const):
            if arg.value != conjunctive:  # false in &, true in |
                return Const(arg.value, span)
            continue
        flat.extend(arg.args if isinstance(arg, kind) else [arg])
    if not flat:
        return Const(conjunctive, span)
    return flat[0] if len(flat) == 1 else kind(tuple(flat), span)


def _to_steps(seconds: float, dt: float, node: Formula) -> float:
    if seconds == math.inf:
        return math.inf
    steps = seconds / dt
    if abs(steps - round(steps)) > 1e-9 * max(1.0, abs(steps)):
        raise FormulaError(
            f"interval end {seconds:g} s in '{to_text(node)}' is not a multiple of dt = {dt:g} s"
        )
    return round(steps)


def discretize(node: Formula, dt: float) -> Formula:
    """The same tree with every interval in integer steps of ``dt`` (``inf`` stays ``inf``)."""
    if dt <= 0:
        raise FormulaError(f"dt must be positive, got {dt}")
    return _Discretize(dt).visit(node)


class _Discretize(Transformer):
    """Every interval ``[lo, hi]`` seconds becomes ``[lo/dt, hi/dt]`` steps."""

    def __init__(self, dt: float) -> None:
        self.dt = dt

    def interval(self, node: Always | Eventually | Until) -> Interval:
        return Interval(_to_steps(node.interval.lo, self.dt, node), _to_steps(node.interval.hi, self.dt, node))


def horizon_steps(node: Formula) -> int:
    """Steps the formula looks ahead: the largest sum of nested (finite) interval bounds."""
    return _Horizon().visit(node)


class _Horizon(Visitor[int]):
    """A temporal node looks ahead its interval's end (its start when unbounded) beyond its operands."""

    def generic_visit(self, node: Formula) -> int:
        return max((self.visit(c) for c in children(node)), default=0)

    def visit_Always(self, node: Always | Eventually | Until) -> int:
        bound = node.interval.hi if node.interval.bounded else node.interval.lo
        return int(bound) + self.generic_visit(node)

    visit_Eventually = visit_Until = visit_Always


def check_names(
    node: Formula,
    regions: Iterable[str],
    agents: Iterable[str] | None = None,
    text: str | None = None,
    source: str = "<formula>",
) -> None:
    """Raise if a proposition names an unknown region or agent.

    ``agents=None`` means an agent's own spec, where ``p@a`` is not allowed.
    With ``text`` the message carries the column of the offending name.
    """
    region_set, agent_set = set(regions), None if agents is None else {str(a) for a in agents}

    def where(prop: Prop) -> str:
        if text is None:
            return source
        line = text.count("\n", 0, prop.span[0]) + 1
        column = prop.span[0] - (text.rfind("\n", 0, prop.span[0]) + 1) + 1
        return f"{source}:{line}:{column}"

    for current in reversed(props(node)):  # the last offending name first, as the messages always did
        if current.name not in region_set:
            raise UnknownNameError("region", current.name, region_set, where(current))
        if current.agent is not None:
            if agent_set is None:
                raise FormulaError(
                    f"{where(current)}: '{current.name}@{current.agent}' names an agent, but an agent's own "
                    f"spec always speaks of itself; write '{current.name}'"
                )
            if current.agent not in agent_set:
                raise UnknownNameError("agent", current.agent, agent_set, where(current))


def compile_spec(
    text: str,
    dt: float,
    regions: Iterable[str],
    agents: Iterable[str] | None = None,
    source: str = "<formula>",
) -> Formula:
    """Parse, check names, convert to PNF and discretise: what every planner consumes."""
    tree = parse(text, source)
    check_names(tree, regions, agents, text, source)
    try:
        return discretize(pnf(tree), dt)
    except FormulaError as err:
        if isinstance(err, FormulaSyntaxError):
            raise
        raise FormulaError(f"{source}: {err}") from None
