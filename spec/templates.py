"""Recognise the shape of a group specification (DESIGN.md §3).

Type I: every proposition names its agent (``p@a``); the hub plans it as is.
Type II: no proposition names an agent, and the formula is one of these
templates (M propositions ``p1..pM``, intervals in steps) or an ``&``/``|``
combination of them:

- reachability  ``F[I1] G[I2] (p1 & ... & pM)``  (``G[I2]`` may be absent),
- reach-avoid   ``(!p1 & ... & !pM) U[I1] G[I2] (p1 & ... & pM)``,
- sequencing    ``F[I1] (p1 & F[I2] (p2 & ... F[IM] pM))``.

The hub assigns one distinct agent per proposition and rewrites the template
as Type I (eq. 6.8, 6.13, 6.18).
"""
from __future__ import annotations

from dataclasses import dataclass

from spec.errors import FormulaError
from spec.mtl.ast import Always, And, Const, Eventually, Formula, Interval, Literal, Or, Until, props, to_text

TEMPLATE_NAMES = (
    "reachability F[I1] G[I2] (p1 & ... & pM)",
    "reach-avoid (!p1 & ... & !pM) U[I1] G[I2] (p1 & ... & pM)",
    "sequencing F[I1] (p1 & F[I2] (p2 & ...))",
    "and '&'/'|' combinations of these",
)
_POINT = Interval(0, 0)


@dataclass(frozen=True)
class Reachability:
    """All of ``props`` occupied at once, within ``reach``, held for ``hold``."""

    props: tuple[str, ...]
    reach: Interval
    hold: Interval


@dataclass(frozen=True)
class ReachAvoid:
    """Nobody in any of ``props`` until all are entered at the same time (within ``reach``), held for ``hold``."""

    props: tuple[str, ...]
    reach: Interval
    hold: Interval


@dataclass(frozen=True)
class Sequencing:
    """``props[i]`` visited within ``windows[i]`` after the visit of ``props[i-1]``."""

    props: tuple[str, ...]
    windows: tuple[Interval, ...]


@dataclass(frozen=True)
class Combination:
    """``&`` (``conjunctive``) or ``|`` of templates."""

    conjunctive: bool
    parts: tuple[Template, ...]


Template = Reachability | ReachAvoid | Sequencing | Combination


@dataclass(frozen=True)
class TypeI:
    """A group spec whose propositions all name agents."""

    agents: tuple[str, ...]


GroupTask = TypeI | Template


def _bare(node: Formula, negated: bool = False) -> str | None:
    """The name of the bare proposition ``p`` (``!p`` when ``negated``) that ``node`` is, else None."""
    if isinstance(node, Literal) and node.negated == negated and node.prop.agent is None:
        return node.prop.name
    return None


def _all_bare(node: Formula) -> tuple[str, ...] | None:
    """``p1 & ... & pM`` of distinct bare propositions, else None."""
    parts = node.args if isinstance(node, And) else (node,)
    bare = [name for name in map(_bare, parts) if name is not None]
    if len(bare) == len(parts):
        names = tuple(bare)
        return names if len(set(names)) == len(names) else None
    return None


def _held(node: Formula) -> tuple[tuple[str, ...], Interval] | None:
    """``G[I2] (p1 & ... & pM)`` or a bare conjunction (held for ``[0,0]``)."""
    if isinstance(node, Always):
        names = _all_bare(node.arg)
        return None if names is None else (names, node.interval)
    names = _all_bare(node)
    return None if names is None else (names, _POINT)


def _sequence(node: Formula) -> Sequencing | None:
    if not isinstance(node, Eventually):
        return None
    inner = node.arg
    name = _bare(inner)
    if name is not None:
        return Sequencing((name,), (node.interval,))
    if isinstance(inner, And) and len(inner.args) == 2:
        head, rest = inner.args
        if isinstance(rest, Literal) and not rest.negated:
            head, rest = rest, head
        name = _bare(head)
        if name is not None:
            tail = _sequence(rest)
            if tail is not None and name not in tail.props:
                return Sequencing((name, *tail.props), (node.interval, *tail.windows))
    return None


def match_template(node: Formula) -> Template | None:
    """The template ``node`` is an instance of, or None."""
    if isinstance(node, Eventually):
        held = _held(node.arg)
        if held is not None:
            return Reachability(held[0], node.interval, held[1])
        return _sequence(node)
    if isinstance(node, Until):
        held = _held(node.rhs)
        avoid = node.lhs.args if isinstance(node.lhs, And) else (node.lhs,)
        avoided = [name for name in (_bare(a, negated=True) for a in avoid) if name is not None]
        if held is not None and len(avoided) == len(avoid) and sorted(avoided) == sorted(held[0]):
            return ReachAvoid(held[0], node.interval, held[1])
        return None
    if isinstance(node, (And, Or)):
        parts = [match_template(a) for a in node.args]
        matched = [p for p in parts if p is not None]
        if len(matched) == len(parts):
            return Combination(isinstance(node, And), tuple(matched))
    return None


def classify_group(formula: Formula) -> GroupTask:
    """Type I or the Type II template of a (PNF) group formula; a clear error otherwise."""
    if isinstance(formula, Const):
        raise FormulaError("the group spec is a constant; write a formula over regions")
    occurrences = props(formula)
    named = [p for p in occurrences if p.agent is not None]
    if named and len(named) == len(occurrences):
        return TypeI(tuple(sorted({p.agent for p in named if p.agent is not None}, key=_agent_order)))
    if named:
        bare = sorted({p.name for p in occurrences if p.agent is None})
        raise FormulaError(
            f"group spec '{to_text(formula)}' mixes propositions with agents (p@a) and without "
            f"({', '.join(bare)}); name an agent for every proposition (Type I) or for none (Type II)"
        )
    template = match_template(formula)
    if template is None:
        raise FormulaError(
            f"group spec '{to_text(formula)}' names no agents but fits no Type II template; the templates are: "
            + "; ".join(TEMPLATE_NAMES)
        )
    return template


def _agent_order(agent: str) -> tuple[int, str]:
    return (0, f"{int(agent):012d}") if agent.isdigit() else (1, agent)


def describe(task: GroupTask, dt: float | None = None) -> str:
    """One line naming the task's type and template; intervals in seconds when ``dt`` is given."""
    def iv(interval: Interval) -> str:
        if dt is None:
            return f"{interval} steps"
        return f"{Interval(interval.lo * dt, interval.hi * dt)} s"

    if isinstance(task, TypeI):
        return f"Type I (agents {', '.join(task.agents)})"
    if isinstance(task, Reachability):
        return f"reachability of {' & '.join(task.props)} within {iv(task.reach)}, held {iv(task.hold)}"
    if isinstance(task, ReachAvoid):
        return f"reach-avoid of {' & '.join(task.props)} within {iv(task.reach)}, held {iv(task.hold)}"
    if isinstance(task, Sequencing):
        return "sequencing " + " then ".join(f"{p} in {iv(w)}" for p, w in zip(task.props, task.windows))
    joiner = " and " if task.conjunctive else " or "
    return "(" + joiner.join(describe(p, dt) for p in task.parts) + ")"


def describe_group(formula: Formula, dt: float | None = None) -> str:
    """``describe(classify_group(formula), dt)`` with the Type II prefix."""
    task = classify_group(formula)
    return describe(task, dt) if isinstance(task, TypeI) else f"Type II {describe(task, dt)}"
