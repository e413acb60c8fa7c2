"""The MTL abstract syntax tree: immutable data, no semantics.

Semantics live in their own modules (``spec.semantics`` for robustness and the
valuation with memory, ``agent`` for the MILP encodings), each a function over
these nodes, in the style of rtamt's one-AST-many-visitors.

Intervals are closed, ``[lo, hi]``; in a parsed formula they are seconds, in a
:func:`spec.mtl.normal.discretize`-d formula they are integer steps. ``hi`` may
be ``math.inf`` (no bound: the rest of the horizon).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Interval:
    """A closed time interval ``[lo, hi]`` relative to the evaluation time."""

    lo: float
    hi: float

    def __str__(self) -> str:
        def fmt(v: float) -> str:
            return "inf" if v == math.inf else (str(int(v)) if float(v).is_integer() else str(v))

        return f"[{fmt(self.lo)},{fmt(self.hi)}]"

    @property
    def bounded(self) -> bool:
        return self.hi != math.inf


UNBOUNDED = Interval(0, math.inf)


@dataclass(frozen=True)
class Const:
    value: bool
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Prop:
    """Proposition ``name`` (a region); ``agent`` set for ``name@agent`` in group specs."""

    name: str
    agent: str | None = None
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Not:
    arg: Formula
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class And:
    args: tuple[Formula, ...]
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Or:
    args: tuple[Formula, ...]
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Implies:
    lhs: Formula
    rhs: Formula
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Always:
    arg: Formula
    interval: Interval = UNBOUNDED
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Eventually:
    arg: Formula
    interval: Interval = UNBOUNDED
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


@dataclass(frozen=True)
class Until:
    """``lhs U[I] rhs``: rhs at some k' in k+I, lhs at every step in [k, k')."""

    lhs: Formula
    rhs: Formula
    interval: Interval = UNBOUNDED
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


Formula = Const | Prop | Not | And | Or | Implies | Always | Eventually | Until
#: the nodes with a time interval
Temporal = Always | Eventually | Until


@dataclass(frozen=True)
class Literal:
    """A leaf of a positive-normal-form formula: proposition ``prop``, negated or not.

    PNF puts a ``!`` only directly over a proposition, so every leaf of a
    PNF formula is ``p`` or ``!p``; :func:`literal` reads one as this type.
    """

    prop: Prop
    negated: bool


def literal(node: Formula) -> Literal:
    """The PNF leaf ``node`` (``p`` or ``!p``); a ``ValueError`` for anything else (not in PNF)."""
    if isinstance(node, Prop):
        return Literal(node, False)
    if isinstance(node, Not) and isinstance(node.arg, Prop):
        return Literal(node.arg, True)
    raise ValueError(f"'{to_text(node)}' is not a proposition or its negation: the formula is not in positive "
                     "normal form; call spec.mtl.pnf first")


def children(node: Formula) -> tuple[Formula, ...]:
    """The direct sub-formulas of ``node``, left to right."""
    if isinstance(node, (Const, Prop)):
        return ()
    if isinstance(node, (Not, Always, Eventually)):
        return (node.arg,)
    if isinstance(node, (And, Or)):
        return node.args
    if isinstance(node, (Implies, Until)):
        return (node.lhs, node.rhs)
    raise TypeError(f"not an MTL node: {node!r}")


def props(node: Formula) -> list[Prop]:
    """Every proposition occurrence, in left-to-right order."""
    if isinstance(node, Prop):
        return [node]
    return [p for child in children(node) for p in props(child)]


def to_text(node: Formula) -> str:
    """Render ``node`` in the concrete syntax accepted by :func:`spec.mtl.parse`."""
    def wrap(child: Formula) -> str:
        text = to_text(child)
        return text if isinstance(child, (Const, Prop, Not, Always, Eventually)) else f"({text})"

    def iv(interval: Interval) -> str:
        return "" if interval == UNBOUNDED else str(interval)

    if isinstance(node, Const):
        return "true" if node.value else "false"
    if isinstance(node, Prop):
        return node.name if node.agent is None else f"{node.name}@{node.agent}"
    if isinstance(node, Not):
        return f"!{wrap(node.arg)}"
    if isinstance(node, And):
        return " & ".join(wrap(a) for a in node.args)
    if isinstance(node, Or):
        return " | ".join(wrap(a) for a in node.args)
    if isinstance(node, Implies):
        return f"{wrap(node.lhs)} -> {wrap(node.rhs)}"
    if isinstance(node, Always):
        return f"G{iv(node.interval)} {wrap(node.arg)}"
    if isinstance(node, Eventually):
        return f"F{iv(node.interval)} {wrap(node.arg)}"
    if isinstance(node, Until):
        return f"{wrap(node.lhs)} U{iv(node.interval)} {wrap(node.rhs)}"
    raise TypeError(f"not an MTL node: {node!r}")
