"""The MTL abstract syntax tree: immutable data, no semantics.

Semantics live in their own modules (``spec.semantics`` for robustness and the
valuation with memory, ``agent`` for the MILP encodings), in the style of
rtamt's one-AST-many-visitors: a traversal is a :class:`Visitor` subclass with
one ``visit_<Node>`` method per node kind, a rewrite a :class:`Transformer`
that overrides only the nodes it changes.

A parsed formula has ``Prop``, ``Not`` and ``Implies`` nodes. Its positive
normal form (:func:`spec.mtl.pnf`, what the semantics and the planners
consume) has none: every leaf is a :class:`Literal`, ``p`` or ``!p``, so the
types say that a negation is over a proposition; a visitor that handles
``Literal`` and not ``Prop``/``Not`` (or a :class:`PnfTransformer`) refuses a
formula that is not in PNF.

Intervals are closed, ``[lo, hi]``; in a parsed formula they are seconds, in a
:func:`spec.mtl.normal.discretize`-d formula they are integer steps. ``hi`` may
be ``math.inf`` (no bound: the rest of the horizon).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar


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


@dataclass(frozen=True)
class Literal:
    """A leaf of a positive-normal-form formula: proposition ``prop``, or its negation when ``negated``.

    :func:`spec.mtl.pnf` puts a ``!`` only directly over a proposition and
    writes every leaf as this node (``p`` or ``!p``), so a PNF formula has no
    ``Prop``, ``Not`` or ``Implies`` nodes; the parser never makes one.
    """

    prop: Prop
    negated: bool = False
    span: tuple[int, int] = field(default=(0, 0), compare=False, repr=False)


Formula = Const | Prop | Literal | Not | And | Or | Implies | Always | Eventually | Until
#: the nodes with a time interval
Temporal = Always | Eventually | Until


R = TypeVar("R")


class Visitor(Generic[R]):
    """A traversal of the AST: ``visit(node, *args)`` calls the subclass's ``visit_<Node>(node, *args)``.

    The method is found along the node's class hierarchy (a subclass of ``Until`` is visited as an ``Until``
    unless the visitor names it); a node kind without a method goes to ``generic_visit`` if the visitor has
    one, else it is a ``TypeError`` naming the visitor and the node.  The dispatch table is built once per
    visitor class.
    """

    _methods: ClassVar[dict[type, Callable[..., Any]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._methods = {}

    def visit(self, node: Formula, *args: Any) -> R:
        method = self._methods.get(type(node))
        if method is None:
            method = self._methods[type(node)] = self._method_for(type(node))
        return method(self, node, *args)

    @classmethod
    def _method_for(cls, node_type: type) -> Callable[..., Any]:
        for kind in node_type.__mro__:
            method = getattr(cls, f"visit_{kind.__name__}", None)
            if method is not None:
                return method
        generic = getattr(cls, "generic_visit", None)
        if generic is not None:
            return generic

        def refuse(_self: Visitor[R], node: Any, *_args: Any) -> R:
            raise TypeError(f"{cls.__name__} does not handle {type(node).__name__} nodes: {node!r}")

        return refuse


class Transformer(Visitor[Formula]):
    """A rewrite of the AST: by default each node is rebuilt from its rewritten children, with the same
    class, span and :meth:`interval`; a subclass overrides the node kinds (or the intervals) it changes."""

    def interval(self, node: Always | Eventually | Until) -> Interval:
        """The interval of the rebuilt temporal node (default: ``node``'s own)."""
        return node.interval

    def visit_Const(self, node: Const) -> Formula:
        return node

    def visit_Prop(self, node: Prop) -> Formula:
        return node

    def visit_Literal(self, node: Literal) -> Formula:
        return node

    def visit_Not(self, node: Not) -> Formula:
        return Not(self.visit(node.arg), node.span)

    def visit_And(self, node: And) -> Formula:
        return type(node)(tuple(self.visit(a) for a in node.args), node.span)

    def visit_Or(self, node: Or) -> Formula:
        return type(node)(tuple(self.visit(a) for a in node.args), node.span)

    def visit_Implies(self, node: Implies) -> Formula:
        return Implies(self.visit(node.lhs), self.visit(node.rhs), node.span)

    def visit_Always(self, node: Always) -> Formula:
        return type(node)(self.visit(node.arg), self.interval(node), node.span)

    def visit_Eventually(self, node: Eventually) -> Formula:
        return type(node)(self.visit(node.arg), self.interval(node), node.span)

    def visit_Until(self, node: Until) -> Formula:
        return type(node)(self.visit(node.lhs), self.visit(node.rhs), self.interval(node), node.span)


class PnfTransformer(Transformer):
    """A rewrite of PNF formulas only: a ``Prop``, ``Not`` or ``Implies`` node is a ``TypeError``."""

    def visit_Prop(self, node: Prop) -> Formula:
        return self.refuse(node)

    def visit_Not(self, node: Not) -> Formula:
        return self.refuse(node)

    def visit_Implies(self, node: Implies) -> Formula:
        return self.refuse(node)

    def refuse(self, node: Formula) -> Formula:
        raise TypeError(f"{type(self).__name__}: '{to_text(node)}' is not in positive normal form (a "
                        f"{type(node).__name__} node); call spec.mtl.pnf first")


class _Children(Visitor[tuple[Formula, ...]]):
    def visit_Const(self, node: Const | Prop | Literal) -> tuple[Formula, ...]:
        return ()

    visit_Prop = visit_Literal = visit_Const

    def visit_Not(self, node: Not | Always | Eventually) -> tuple[Formula, ...]:
        return (node.arg,)

    visit_Always = visit_Eventually = visit_Not

    def visit_And(self, node: And | Or) -> tuple[Formula, ...]:
        return node.args

    visit_Or = visit_And

    def visit_Implies(self, node: Implies | Until) -> tuple[Formula, ...]:
        return (node.lhs, node.rhs)

    visit_Until = visit_Implies


_CHILDREN = _Children()


def children(node: Formula) -> tuple[Formula, ...]:
    """The direct sub-formulas of ``node``, left to right."""
    return _CHILDREN.visit(node)


class _Leaves(Visitor[list[Prop]]):
    """The propositions under a node (bare or in a literal), left to right."""

    def visit_Prop(self, node: Prop) -> list[Prop]:
        return [node]

    def visit_Literal(self, node: Literal) -> list[Prop]:
        return [node.prop]

    def generic_visit(self, node: Formula) -> list[Prop]:
        return [p for child in children(node) for p in self.visit(child)]


class _Literals(Visitor[list[Literal]]):
    def visit_Literal(self, node: Literal) -> list[Literal]:
        return [node]

    def generic_visit(self, node: Formula) -> list[Literal]:
        return [leaf for child in children(node) for leaf in self.visit(child)]


_PROPS, _LITERALS = _Leaves(), _Literals()


def props(node: Formula) -> list[Prop]:
    """Every proposition occurrence (negated or not, in a literal or not), in left-to-right order."""
    return _PROPS.visit(node)


def literals(node: Formula) -> list[Literal]:
    """Every leaf of a PNF formula, in left-to-right order (a parsed formula has none: see :func:`props`)."""
    return _LITERALS.visit(node)


class _Text(Visitor[str]):
    """The concrete syntax of a node; operands that are not atoms or prefix operators are parenthesised."""

    def wrap(self, child: Formula) -> str:
        text = self.visit(child)
        return text if isinstance(child, (Const, Prop, Literal, Not, Always, Eventually)) else f"({text})"

    @staticmethod
    def interval(interval: Interval) -> str:
        return "" if interval == UNBOUNDED else str(interval)

    def visit_Const(self, node: Const) -> str:
        return "true" if node.value else "false"

    def visit_Prop(self, node: Prop) -> str:
        return node.name if node.agent is None else f"{node.name}@{node.agent}"

    def visit_Literal(self, node: Literal) -> str:
        return f"!{self.visit_Prop(node.prop)}" if node.negated else self.visit_Prop(node.prop)

    def visit_Not(self, node: Not) -> str:
        return f"!{self.wrap(node.arg)}"

    def visit_And(self, node: And) -> str:
        return " & ".join(self.wrap(a) for a in node.args)

    def visit_Or(self, node: Or) -> str:
        return " | ".join(self.wrap(a) for a in node.args)

    def visit_Implies(self, node: Implies) -> str:
        return f"{self.wrap(node.lhs)} -> {self.wrap(node.rhs)}"

    def visit_Always(self, node: Always) -> str:
        return f"G{self.interval(node.interval)} {self.wrap(node.arg)}"

    def visit_Eventually(self, node: Eventually) -> str:
        return f"F{self.interval(node.interval)} {self.wrap(node.arg)}"

    def visit_Until(self, node: Until) -> str:
        return f"{self.wrap(node.lhs)} U{self.interval(node.interval)} {self.wrap(node.rhs)}"


def to_text(node: Formula) -> str:
    """Render ``node`` in the concrete syntax accepted by :func:`spec.mtl.parse`."""
    return _Text().visit(node)
