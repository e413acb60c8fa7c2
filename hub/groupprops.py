"""Group atomic propositions (Algorithm 14, eq. 6.5) over the joint output space.

In a Type I formula every conjunction ``p_1@l_1 & ... & p_M@l_M`` (of positive
propositions of distinct agents, which must hold at the same step) becomes one
*joint* proposition ``pi' = O(p_1) x ... x O(p_M)`` in the space of the stacked
outputs ``(y^{l_1}, .., y^{l_M})``: block-diagonal ``A``, stacked ``b``, so its
robustness is the exact signed distance in the joint space (depth = the
smallest block depth; outside: the root of the summed squared block distances).
Every other proposition occurrence (``!p@l``, a lone ``p@l``) is a joint
proposition with one member.

The rewritten formula names each joint proposition ``pi`` as both region and
"agent" of :mod:`spec.semantics`' group semantics: the joint trajectory of
``pi`` is the stacked outputs of its members and its region is the product
polytope. The critical leaf then carries the step and the joint proposition
whose members each get "be in my block of ``pi`` at step k" (or "stay out of
p" for a negated one).

The renaming hides the reach-avoid pattern from the names (``!wp1@1`` against
``wp1@1 & wp2@3``), so an ``Until`` that was the pattern before it is kept as
:class:`spec.semantics.engine.ReachAvoidUntil`: its closing segment stays free,
as in the group spec the plans are judged on (DESIGN.md §7).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from spec.geometry import Polytope
from spec.messages import HubConstraint
from spec.mtl.ast import And, Formula, Literal, PnfTransformer, Prop, Until, literals
from spec.semantics import Leaf
from spec.semantics.engine import ReachAvoidUntil, is_reach_avoid


@dataclass(frozen=True)
class JointProp:
    """A joint proposition: ``members`` are ``(agent, region)`` pairs that must hold at the same step."""

    name: str
    members: tuple[tuple[str, str], ...]

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(agent for agent, _ in self.members)


@dataclass(frozen=True)
class GroupView:
    """A Type I formula rewritten over joint propositions, with their member lists."""

    formula: Formula
    joints: Mapping[str, JointProp]

    def trajectories(self, outputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Each joint proposition's trajectory: its members' outputs side by side, (N, sum ny); also
        their control points (H, m, ny) side by side, (H, m, sum ny) (the joint motion's curve)."""
        return {name: np.concatenate([outputs[a] for a in joint.agents], axis=-1)
                for name, joint in self.joints.items()}

    def regions(self, regions: Mapping[str, Polytope]) -> dict[str, Polytope]:
        """Each joint proposition's set ``O(p_1) x ... x O(p_M)``; a missing region drops the joint set
        (the semantics then read it as empty: robustness ``-inf``)."""
        out = {}
        for name, joint in self.joints.items():
            if all(region in regions for _, region in joint.members):
                out[name] = Polytope.product([regions[region] for _, region in joint.members])
        return out

    def frozen_leaves(self, last_step: int) -> set[Leaf]:
        """Every leaf at steps ``0..last_step`` (the start state and the executed past: nothing changes them)."""
        occurrences = _leaf_kinds(self.formula)
        samples = {Leaf(step, name, negated, name) for name, negated in occurrences for step in range(last_step + 1)}
        return samples | {Leaf(step, name, negated, name, True) for name, negated in occurrences
                          for step in range(last_step)}

    def constraints(self, leaf: Leaf, regions: Mapping[str, Polytope], dt: float, tag: str) -> dict[str, HubConstraint]:
        """The constraint each member of ``leaf``'s joint proposition gets: its own block at ``leaf.step``."""
        joint = self.joints[leaf.prop]
        t = leaf.step * dt
        when = f"from {t:.1f} s to {t + dt:.1f} s" if leaf.segment else f"at {t:.1f} s"
        names = ", ".join(joint.agents)
        out = {}
        for agent, region in joint.members:
            if leaf.negated:
                label = f"stay out of {region} {when} (group)"
            elif len(joint.members) > 1:
                label = f"be in {region} with agents {names} {when} (group)"
            else:
                label = f"be in {region} {when} (group)"
            out[agent] = HubConstraint("avoid" if leaf.negated else "reach", leaf.step, regions[region], tag, label,
                                       segment=leaf.segment)
        return out

    def describe(self, leaf: Leaf, dt: float) -> str:
        """Human text of a group leaf, e.g. ``wp1@1 & wp2@3 at 5.0 s``."""
        when = (f"from {leaf.step * dt:.1f} s to {(leaf.step + 1) * dt:.1f} s" if leaf.segment
                else f"at {leaf.step * dt:.1f} s")
        return f"{'!' if leaf.negated else ''}({leaf.prop}) {when}"


def _leaf_kinds(node: Formula) -> set[tuple[str, bool]]:
    """The (region, negated) pairs of a PNF formula's leaves."""
    return {(leaf.prop.name, leaf.negated) for leaf in literals(node)}


def group_view(formula: Formula) -> GroupView:
    """Rewrite a Type I (PNF, discretized) formula over joint propositions (Alg. 14)."""
    view = _JointView()
    return GroupView(view.visit(formula), view.joints)


class _JointView(PnfTransformer):
    """Each ``p@a`` becomes a joint proposition; the ``p@a`` conjuncts of one ``&`` over distinct agents
    merge into one joint proposition (their conjunction at one instant)."""

    def __init__(self) -> None:
        self.joints: dict[str, JointProp] = {}

    def joint(self, members: list[tuple[str, str]]) -> Prop:
        name = " & ".join(f"{region}@{agent}" for agent, region in members)
        self.joints.setdefault(name, JointProp(name, tuple(members)))
        return Prop(name, name)

    def single(self, prop: Prop) -> Prop:
        if prop.agent is None:
            raise ValueError(f"proposition {prop.name!r} names no agent; rewrite Type II templates first")
        return self.joint([(prop.agent, prop.name)])

    def visit_Literal(self, node: Literal) -> Formula:
        return Literal(self.single(node.prop), node.negated)

    def visit_And(self, node: And) -> Formula:
        members: list[tuple[str, str]] = []
        rest: list[Formula] = []
        for arg in node.args:
            if (isinstance(arg, Literal) and not arg.negated and arg.prop.agent is not None
                    and arg.prop.agent not in {a for a, _ in members}):
                members.append((arg.prop.agent, arg.prop.name))
            else:
                rest.append(self.visit(arg))
        merged = [Literal(self.joint(members))] if members else []
        args = tuple(merged + rest)
        return args[0] if len(args) == 1 else And(args)

    def visit_Until(self, node: Until) -> Formula:  # joint names hide the reach-avoid pattern: keep it (§7)
        until = ReachAvoidUntil if is_reach_avoid(node) else Until
        return until(self.visit(node.lhs), self.visit(node.rhs), node.interval)
