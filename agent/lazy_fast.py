"""The fast strategy: the same search over constraint sets as Algorithms 5-8, each step engineered for speed.

* every avoid constraint is held by **one committed face** (one row), so each
  iteration is an LP re-solved from the last basis, not a branch-and-bound;
* the critical leaf brings along the violated leaves of the same proposition
  that its branch requires anyway (``agent.critical`` obligations): all such
  steps to reach; to avoid, the consecutive run of steps, held on one face
  chosen by LP among the faces that cross the set (so the straight segments
  between those samples stay out too);
* once the spec holds, a local search by LP moves the face switches along
  each run (a step takes its neighbour's face) while the cost drops;
* at a critical disjunction the best leaf of each other branch (one per
  proposition) is offered as an alternative: the loop weighs the branches by
  their complete plans (:meth:`agent.search.LazySearch.weigh`, best-first on
  their LP with committed faces: a guide, not a bound);
* when the held faces make the LP infeasible, the faces of the rows in the
  LP's IIS are freed (a small MILP), then those nearby, then all; only a set
  of constraints infeasible on every face goes to the exact IIS/NF machinery
  (:mod:`agent.lazy_exact`).

The portfolio around it (:func:`agent.search.route`): a problem whose full
encoding is small, or choice-heavy and at most middle-sized, is not searched
but planned with the full encoding; a larger choice-heavy one is searched and
the search's plan is the full encoding's MIP start; a conflict learnt on the search's own path, or a stall (NF
growing in the branches), hands the problem to the full encoding under a
time cap that grows with the time spent (:meth:`FastStrategy.decide`), so
"infeasible" costs about what the full encoding costs; ``--improve``
(:meth:`FastStrategy.polish`) follows a feasible plan with the relaxed full
encoding of :mod:`agent.improve`, which proves it optimal or finds the optimum;
without it the same MILP (full encoding, up to IMPROVE_FULL_BINARIES) follows a
plan whose weighed disjunction was cut with branches open.

Guarantees: every plan it returns meets the spec with margin rho (as the
exact strategy's); "infeasible" only with a proof (the full encoding, or the
complete IIS/NF machinery), so it is never wrong; complete, given the time
(the full encoding's cap grows without bound). Not optimal by itself:
committed faces and the disjunction chosen by the valuation make each
plan locally optimal (no face move and no weighed branch is cheaper); plans
of the full encoding and of ``--improve`` are optimal (``optimal`` is set).
On a conjunctive spec (only ``&``, ``G``) the branch and bound over the faces
(:mod:`agent.face_bound`) follows, with at most ``PROOF_FACTOR`` times the
search's LPs, when its root bound is within ``TREE_ROOT_GAP`` of the plan's
cost: optimal (and ``optimal`` set) when its tree closes.
"""
from __future__ import annotations

import math
import time

import numpy as np

from agent.backend import Solution
from agent.evaluation import Evaluation
from agent.face_bound import bound_faces, conjunctive, solved_root
from agent.full import full_binaries, solve_routed
from agent.improve import relaxed_full
from agent.lazy_exact import elastic, verdict
from agent.requirements import AVOID, GUARD, HUB, REACH, SPEC, Requirement, RequirementKey, possible_faces
from agent.search_state import ROBUSTNESS_TOL, Choice, Entry, Outcome, SearchState, same_set, set_key, spec_requirement
from spec.semantics import Leaf

#: fast repair: faces within this many steps of a conflict are freed together before all are
REPAIR_REACH = 3
#: sets in NF (conflicts learnt, dead ends, in any branch) after which the full encoding decides
DECIDE_AFTER = 4
#: the full encoding deciding a stalled search may take this many times the search's time (at least the floor)
DECIDE_FACTOR = 4.0
DECIDE_FLOOR_S = 0.5
#: up to this many binaries the improvement MILP is the full encoding with the cost cut (one MILP, faster
#: than the relaxation's rounds on the choice-heavy families and random scenes), above it the relaxation
IMPROVE_FULL_BINARIES = 400
#: conjunctive specs: the branch and bound over the faces may solve this many times the LPs the search took
#: to its first plan (before its face moves). Chosen on 108 searched conjunctive random scenes that are not
#: benchmark cases (seeds 1000-1999): proven optimal in 83 of them (72 with the root alone, which is the
#: search's own first LP, so no LP at all; 98 with 2x; half of all the search's LPs: 73)
PROOF_FACTOR = 1.0
#: ... and only when its root bound (the search's LP before any avoid constraint) is at most this far below the
#: plan's cost, relatively. Chosen on the same scenes and phi1 at H = 24-56 but 40 (115 trees, none of them a
#: benchmark case): no tree with its root further below closed (the largest gap of a closed tree: 32 %), and
#: no tree improved a plan; phi1's root is 55-58 % below at every horizon, so phi1 gets no tree
TREE_ROOT_GAP = 0.35
#: the improvement MILP may take this many times the search's own time (and at least POLISH_FLOOR_S)
POLISH_FACTOR = 20.0
POLISH_FLOOR_S = 0.05


class FastStrategy:
    """LP-first: committed faces, obligations in batches, face local search, face repair before IIS."""

    name = "fast"
    restarts_on_change = True  # the committed faces may only have suited what changed

    def __init__(self, polish_choices: bool = False, warm_full: bool = False) -> None:
        self.polish_choices = polish_choices  # feasible plans: the improvement MILP
        self.warm_full = warm_full  # feasible plans: the full encoding with the plan as its MIP start
        self.begin(time.monotonic())

    # ------------------------------------------------------------------ what to enforce
    def choose(self, state: SearchState, ev: Evaluation) -> Choice | None:
        """The critical leaf with the violated obligations of its branch on the same proposition,
        and the best leaf of every other branch of the critical disjunctions (one per proposition)."""
        found = state.critical_leaf(ev)
        if found is None:
            return None
        leaf, path, blocked = found
        p = state.problem
        active = state.keys

        def violated(o: Leaf) -> bool:
            return ev.leaf(o.prop, o.agent, o.negated, o.segment)[o.step] < 0

        same = {o.step for o in path.obligations
                if (o.prop, o.negated, o.agent, o.segment) == (leaf.prop, leaf.negated, leaf.agent, leaf.segment)
                and o not in active and o not in blocked and violated(o)}
        steps = {leaf.step}
        if leaf.negated:  # the consecutive run of violating steps around the critical one
            for direction in (-1, 1):
                k = leaf.step + direction
                while k in same:
                    steps.add(k)
                    k += direction
        else:
            steps |= same
        batch = [spec_requirement(p, Leaf(k, leaf.prop, leaf.negated, leaf.agent, leaf.segment)) for k in sorted(steps)]
        alternatives: list[list[Requirement]] = []
        seen = {(leaf.prop, leaf.negated)}
        for alt in sorted(path.alternatives, key=lambda a: -a.value):
            group = (alt.leaf.prop, alt.leaf.negated)
            if group in seen or alt.leaf in active or alt.leaf in blocked or alt.leaf.step < state.first_free_step:
                continue
            seen.add(group)
            alternatives.append([spec_requirement(p, alt.leaf)])
        return Choice(batch, alternatives)

    def hold(self, req: Requirement) -> int | None:
        return None if req.kind == REACH else 0

    # ------------------------------------------------------------------ adding constraints
    def enforce(self, state: SearchState, batch: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        """Reach: rows; a guard: the face the plan moves along; a run to avoid: one face chosen by LP."""
        if batch[0].kind == REACH:
            for r in batch:
                state.add(r)
            return state.solve(deadline)
        if batch[0].source == GUARD:  # keep going the way the plan goes
            states = state.program.states(x)
            for r in batch:
                state.add(r, r.best_face(states))
            return state.solve(deadline)
        return self._add_run(state, batch, x, deadline)

    def _add_run(self, state: SearchState, run: list[Requirement], x: np.ndarray, deadline: float | None) -> Solution:
        """Hold a run of consecutive avoid steps outside one polytope, on one face.

        The face is the cheapest by LP among the usable ones. When the path goes
        through the set (the free samples right before and after the run are
        outside opposite faces, normals more than 120 degrees apart), holding the
        whole run on one of those two means waiting or rushing, which only
        defers the crossing: they are tried only if no other face works. (A path
        that clips a corner leaves by an adjacent face, which stays a candidate.)
        :meth:`improve` later moves the run's ends to their neighbours' faces where that is cheaper.
        """
        states = state.program.states(x)
        held = {e.req.step for e in state.entries if same_set(e.req, run[0])}
        sides = [run[0].best_face(states, k) for k in (run[0].step - 1, run[-1].step + 1)
                 if state.first_free_step <= k <= state.problem.horizon and k not in held]
        normals = run[0].normals
        through = run[0].source == SPEC and len(sides) == 2 and normals[sides[0]] @ normals[sides[1]] < -0.5
        deferring = set(sides) if through else set()
        usable = set.intersection(*(set(possible_faces(state.program, r)) for r in run))
        best: tuple[int, Solution] | None = None
        # the face needing the smallest push goes last: when it wins, its rows stay in unsolved again
        margins = Requirement.margins_of(run, states)
        push = {f: sum(max(0.0, m[f]) for m in margins) for f in usable}
        for faces in (sorted(usable - deferring, key=lambda f: -push[f]),
                      sorted(usable & deferring, key=lambda f: -push[f])):
            for i, face in enumerate(faces):
                start = len(state.entries)
                for r in run:
                    state.add(r, face)
                trial = state.solve(deadline)
                if trial.status == "optimal" and (best is None or trial.objective < best[1].objective - 1e-9):
                    best = (face, trial)
                if i < len(faces) - 1 or best is None or best[0] != face:
                    state.rewind(start)  # the last trial stays in when it is the best
            if best is not None:
                break
        if best is None:  # no face works with the faces held so far: hold the nearest one, infeasible
            for r in run:
                state.add(r, max(usable, key=lambda f: -push[f]) if usable else 0)
            return state.solve(deadline)
        if state.entries and state.entries[-1].req is run[-1] and state.entries[-1].face == best[0]:
            state.solution = best[1]
            return best[1]
        for r in run:
            state.add(r, best[0])
        return state.solve(deadline)

    # ------------------------------------------------------------------ improving a plan
    def improve(self, state: SearchState, deadline: float | None) -> bool:
        """Local search on the committed faces by LP: move face switches along each chain.

        A chain is the steps held outside one set. Moves: a step next to a face
        switch takes its neighbour's face; a chain end takes the face its free
        neighbour sample is outside of. A move is kept when the LP optimum
        drops. Returns whether anything improved.
        """
        if state.settled:
            return False
        sol = state.solution
        assert sol is not None, "the faces are searched from a solved LP"
        improved = False
        work = self._face_moves(state, None)
        tried: set[tuple[RequirementKey, int]] = set()
        faces = {e.req.key: e.face for e in state.entries if e.face is not None}
        solved = {frozenset(faces.items())}  # face sets whose LP was solved: none is cheaper than sol
        rescan = False  # something improved since the last scan of every chain
        while work or rescan:
            if deadline is not None and time.monotonic() >= deadline:
                break
            if not work:  # a later move can make an earlier one pay: scan all chains again
                work, rescan = self._face_moves(state, None), False
                continue
            key, face = work.pop()
            entry = next((e for e in state.entries if e.req.key == key), None)
            if entry is None or entry.face is None or entry.face == face or (key, face) in tried:
                continue
            if not _binds(sol, entry):  # no longer, since the move was listed: it cannot pay now
                continue
            tried.add((key, face))
            if face not in possible_faces(state.program, entry.req):
                continue
            old = entry.face
            faces[key] = face
            candidate = frozenset(faces.items())
            if candidate in solved:  # rejected before, or a set this search already left for a cheaper one
                faces[key] = old
                continue
            solved.add(candidate)
            state.set_faces({key: face})
            trial = state.solve(deadline)
            if trial.status == "optimal" and trial.objective < sol.objective - 1e-7 * max(1.0, abs(sol.objective)):
                sol, improved, rescan = trial, True, True
                tried = {(key, old)}
                work.extend(self._face_moves(state, entry.req))
            else:
                faces[key] = old
                state.set_faces({key: old})
                state.solution = sol
        state.settled = True
        return improved

    def _face_moves(self, state: SearchState, around: Requirement | None) -> list[tuple[RequirementKey, int]]:
        """Candidate (entry, face) moves, at every switch and chain end (or only next to ``around``)."""
        sol = state.solution
        assert sol is not None and sol.x is not None, "the faces are searched from a solved LP"
        states = state.program.states(sol.x)
        chains: dict[tuple, dict[int, Entry]] = {}
        for e in state.entries:
            if e.face is not None and e.req.source != GUARD:
                chains.setdefault(set_key(e.req), {})[e.req.step] = e
        moves: list[tuple[RequirementKey, int]] = []
        for chain in chains.values():
            for k, e in chain.items():
                if around is not None and (not same_set(e.req, around) or abs(k - around.step) > 1):
                    continue
                if not _binds(sol, e):
                    continue
                for j in (k - 1, k + 1):
                    if j in chain:
                        neighbour = chain[j].face
                        assert neighbour is not None, "a chain holds committed faces only"
                        if neighbour != e.face:
                            moves.append((e.req.key, neighbour))
                    elif state.first_free_step <= j <= state.problem.horizon:
                        moves.append((e.req.key, e.req.best_face(states, j)))
        return moves

    # ------------------------------------------------------------------ the portfolio
    def begin(self, started: float) -> None:
        self._started, self._decide_at = started, DECIDE_AFTER

    def decide(self, state: SearchState, deadline: float | None, conflict: bool = False,
               stall: bool = False) -> Outcome | None:
        """A conflict on the search's own path, or DECIDE_AFTER more sets in NF (in any branch): the
        search is about to explore alternatives that may all fail. The full encoding settles it --
        infeasible, or the optimal plan -- if it can within DECIDE_FACTOR times the time spent so far
        (at least DECIDE_FLOOR_S, within the deadline); else the search goes on, and asks again at the
        next stall with a cap grown by the time spent meanwhile: the caps grow geometrically, so a
        stalled search ends within about ``(1 + 1 / DECIDE_FACTOR)`` times the full encoding's time
        plus its own. With ``warm_full`` (a choice-heavy problem: the full encoding is the answer, the
        search looked for its MIP start) the first conflict on the search's own path asks it, before its IIS
        is looked for, or DECIDE_AFTER sets in NF, without a cap of its own."""
        if self.warm_full:  # with a budget, half of what is left (the search may still find a plan)
            if not (stall or conflict or len(state.nf) >= self._decide_at):
                return None
            cap = None if deadline is None else time.monotonic() + (deadline - time.monotonic()) / 2
        elif stall or not (conflict or len(state.nf) >= self._decide_at):
            return None
        else:
            self._decide_at = len(state.nf) + DECIDE_AFTER
            now = time.monotonic()
            cap = now + max(DECIDE_FLOOR_S, DECIDE_FACTOR * (now - self._started))
            cap = cap if deadline is None else min(cap, deadline)
        _, sol = solve_routed(state.problem, [e.req for e in state.entries if e.req.source == HUB], cap)
        state.counters.milp_solves += 1
        if sol.status == "infeasible":  # explained by the conflicts the search found, if any
            outcome = verdict(state, state.conflicts) if state.conflicts else Outcome(
                "infeasible", None, "infeasible: no trajectory satisfies the specification within the horizon "
                "(the full MILP encoding is infeasible)")
            outcome.method = "full"
            return outcome
        if sol.status == "optimal":
            assert sol.x is not None, "an optimal solve has a solution"
            return _adopt(state, sol.x, "full", optimal=True)
        return None

    def polish(self, state: SearchState, outcome: Outcome, deadline: float | None, spent_s: float,
               plan_lps: int) -> Outcome:
        """A feasible plan of a conjunctive spec (only ``&``, ``G``): the branch and bound over its faces
        (:mod:`agent.face_bound`), with at most ``PROOF_FACTOR`` times the LPs the search took to its first
        plan, unless its root bound is further than ``TREE_ROOT_GAP`` below the plan's cost: the optimum,
        proven when the tree closes (``optimal``), else the best plan it found.

        A feasible plan of the search: look for a cheaper one with the improvement MILP under the cut
        ``J < J(plan)`` -- the full encoding (up to IMPROVE_FULL_BINARIES binaries), else the relaxed full
        encoding from the avoid leaves the search holds (``relaxed_full``, a relaxation); either way its
        answer is a proof -- for at most ``POLISH_FACTOR`` times the search's time (and half of what is
        left of a budget). "optimal": its plan (checked against the spec) is the optimum; "no-better":
        the search's plan is; else (out of time) the search's plan stays, unproven.

        Without ``--improve`` the same, with the full encoding only (up to IMPROVE_FULL_BINARIES), when
        the search cut a weighed disjunction with branches open (``state.open_choice``): the choice it
        made there is a guess of the valuation, the rest of its plan is not."""
        if outcome.method:  # decided by the full encoding already
            return outcome
        outcome.method = self.name
        if self.warm_full and outcome.status == "feasible" and outcome.x is not None:
            return self._warm_full(state, outcome, deadline)
        if (outcome.status == "feasible" and conjunctive(state.problem.formula) and not state.open_choice
                and state.program.model.num_integer == 0 and _worth_a_tree(state)):
            bound = bound_faces(state, max(1, math.ceil(PROOF_FACTOR * plan_lps)), deadline)
            outcome.x, outcome.optimal = bound.x, bound.proven
            if bound.proven:
                return outcome
        if not (self.polish_choices or state.open_choice) or outcome.status != "feasible" or outcome.x is None:
            return outcome
        hub = [e.req for e in state.entries if e.req.source == HUB]
        small = full_binaries(state.problem, hub, IMPROVE_FULL_BINARIES) <= IMPROVE_FULL_BINARIES
        if not (small or self.polish_choices):
            return outcome
        now = time.monotonic()
        cap = now + max(POLISH_FLOOR_S, POLISH_FACTOR * spent_s)
        if deadline is not None:  # a budget (the runtime's re-plans): at most half of what is left
            cap = min(cap, now + (deadline - now) / 2)
        if small:
            _, sol = solve_routed(state.problem, hub, cap, cheaper_than=outcome.x)
            state.counters.milp_solves += 1
            status, x = {"optimal": "optimal", "infeasible": "no-better"}.get(sol.status, "timeout"), sol.x
        else:
            found = relaxed_full(state, cap, outcome.x)
            status, x = found.status, found.x
        if status == "optimal":
            assert x is not None, "an optimal MILP has a plan"
            if state.evaluate(x).value() >= -ROBUSTNESS_TOL:
                return _adopt(state, x, "improvement-milp", optimal=True)
            return outcome
        outcome.optimal = status == "no-better"
        return outcome

    def _warm_full(self, state: SearchState, outcome: Outcome, deadline: float | None) -> Outcome:
        """A choice-heavy problem (:func:`agent.search.route`): the full encoding with the search's plan as
        its MIP start -- the optimum (``method: "full"``) within the deadline (a budget: half of what is
        left), else the search's plan, unproven."""
        assert outcome.x is not None, "a feasible plan has a solution"
        cap = None if deadline is None else time.monotonic() + (deadline - time.monotonic()) / 2
        hub = [e.req for e in state.entries if e.req.source == HUB]
        _, sol = solve_routed(state.problem, hub, cap, start=outcome.x)
        state.counters.milp_solves += 1
        if sol.status == "optimal":
            assert sol.x is not None, "an optimal solve has a solution"
            return _adopt(state, sol.x, "full", optimal=True)
        return outcome

    # ------------------------------------------------------------------ repairing a conflict
    def repair(self, state: SearchState, deadline: float | None) -> tuple[bool, list[Requirement] | None]:
        """The LP on the held faces is infeasible: change faces before blaming the constraints.

        The rows of the LP's irreducible infeasible subsystem point at the
        suspects; their faces alone are freed (a small MILP, the others stay
        held) and re-committed from its solution. If that fails and the
        suspects cannot hold together on any faces, they are where the IIS is
        (returned); otherwise every face is freed. Returns (repaired, suspects).

        A repair that runs out of time puts the faces it freed back: the next
        re-plan (the runtime keeps the search warm) then starts from the LP on
        the held faces, not from the same slow MILP again and again.
        """
        held = {e.req.key: e.face for e in state.entries if e.face is not None}
        repaired, suspects = self._repair_faces(state, deadline)
        if not repaired and deadline is not None and time.monotonic() >= deadline:
            state.set_faces(held)
        return repaired, suspects

    def _repair_faces(self, state: SearchState, deadline: float | None) -> tuple[bool, list[Requirement] | None]:
        """:meth:`repair`'s search: the suspects' faces, then those near them, then every face."""
        rows = state.program.model.conflict_rows()
        suspects: list[Entry] = []
        if rows:
            hit = set(rows)
            ends = [e.rows for e in state.entries[1:]] + [state.program.model.num_rows]
            suspects = [e for e, end in zip(state.entries, ends) if any(r in hit for r in range(e.rows, end))]
        free = {e.req.key: None for e in suspects if e.face is not None}
        if free:
            state.set_faces(free)
            sol = state.solve(deadline)
            if sol.status == "optimal":
                assert sol.x is not None, "an optimal solve has a solution"
                _commit_faces(state, sol.x, set(free))
                return state.solve(deadline).status == "optimal", None
            if (sol.status == "infeasible"
                    and elastic(state, [e.req for e in suspects], [], deadline)[0].status == "infeasible"):
                return False, [e.req for e in suspects]
            near = {e.req.step for e in suspects}
            wider = {e.req.key: None for e in state.entries
                     if e.face is not None and any(abs(e.req.step - k) <= REPAIR_REACH for k in near)}
            state.set_faces(wider)
            sol = state.solve(deadline)
            if sol.status == "optimal":
                assert sol.x is not None, "an optimal solve has a solution"
                _commit_faces(state, sol.x, set(wider) | set(free))
                return state.solve(deadline).status == "optimal", None
        released = _release_faces(state, deadline)
        return released is not None and released.status == "optimal", None


def _worth_a_tree(state: SearchState) -> bool:
    """Whether the face tree may close within its budget: its root bound, when the search solved that LP,
    within TREE_ROOT_GAP of the plan's cost (unknown: it may)."""
    root, plan = solved_root(state), state.solution
    if root is None or plan is None:
        return True
    return plan.objective - root.objective <= TREE_ROOT_GAP * max(1e-9, abs(plan.objective))


def _binds(sol: Solution, entry: Entry) -> bool:
    """Whether the entry's rows bind at the LP optimum ``sol`` (a nonzero dual; True without duals). One that
    does not can trade its face for no cheaper plan: without its rows the optimum is the same, and another
    face only adds rows to that LP."""
    duals = sol.duals
    return duals is None or max(map(abs, duals[entry.rows:entry.rows + entry.req.size].tolist())) > 1e-9


def _commit_faces(state: SearchState, x: np.ndarray, keys: set[RequirementKey] | None = None) -> None:
    """Hold each avoid entry (in ``keys``, or all) on the face the solution ``x`` uses."""
    states = state.program.states(x)
    faces = {e.req.key: e.req.best_face(states) for e in state.entries
             if e.req.kind == AVOID and (keys is None or e.req.key in keys)}
    state.set_faces(faces)


def _release_faces(state: SearchState, deadline: float | None) -> Solution | None:
    """LP infeasible: free every committed face; re-commit if the MILP is feasible."""
    committed = {e.req.key: None for e in state.entries if e.face is not None}
    if not committed:
        return None
    state.set_faces(committed)
    sol = state.solve(deadline)
    if sol.status == "optimal":
        assert sol.x is not None, "an optimal solve has a solution"
        _commit_faces(state, sol.x)
        return state.solve(deadline)
    return sol


def _adopt(state: SearchState, x: np.ndarray, method: str, optimal: bool) -> Outcome:
    """A plan of the relaxed full encoding as the search's answer (its solution, for the cost)."""
    cost = state.program.cost
    state.solution = Solution("optimal", x, float(cost @ x[: len(cost)]), 0.0, True)
    return Outcome("feasible", x, method=method, optimal=optimal)
