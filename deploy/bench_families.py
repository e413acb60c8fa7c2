"""Choice-heavy benchmark tasks and random scenes: lazy fast mode against the full encoding's optimum.

Families (double integrator, dt = 1 s, |a| <= 1 m/s^2, |v| <= 3 m/s, seeded layouts on a
20 m x 20 m arena, rho = 0.2 m):

* ``pairs``: visit one target of each of 5 pairs, avoid an obstacle:
  ``G !obs & (F a1 | F b1) & ... & (F a5 | F b5)``;
* ``keys``: keys before doors, then the goal, avoid a wall:
  ``(!door1 U key1) & (!door2 U key2) & F goal & G !wall``;
* ``hold``: hold one of two targets for 5 s, then the goal, avoid an obstacle:
  ``F ((G[0,5] t1 | G[0,5] t2) & F goal) & G !obs``;
* ``stones``: always on one of 15 stepping stones, reach the last: ``G (s1 | ... | s15) & F s15``;
* ``tight``: ``G !obs & F goal`` one step shorter than the shortest feasible horizon (infeasible).

Random scenes: one robot, an obstacle or two, a goal and an alternative, on
templates with ``|``, ``F``, ``U`` and ``G`` (seeded); the gap is the fast
plan's cost over the full encoding's optimum.
"""
from __future__ import annotations

import math
import random
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from agent import AgentPlanner, PlannerOptions
from spec.kinds import Encoding
from spec.scenario import Scenario, parse_scenario

FAMILIES = ("pairs", "keys", "hold", "stones", "tight")
#: two horizons per family (tight: one step short of the shortest feasible one, and that one)
HORIZONS = {"pairs": (16, 20), "keys": (20, 24), "hold": (14, 16), "stones": (12, 16)}
RANDOM_TEMPLATES = (
    "G !obs & G[4.5,6] goal",
    "G !obs & G !obs2 & G[5,6] goal",
    "G !obs & F[3,6] goal",
    "(!obs) U[0,6] goal",
    "G !obs & F (goal | alt)",
    "G[0,3] !obs & F[4,6] G[0,1] goal",
    "G !obs & G !obs2 & (F goal | F alt)",
)


def _box(name: str, x: tuple[float, float], y: tuple[float, float]) -> str:
    return f"[regions.{name}]\nbox = {{ x = [{x[0]:.2f}, {x[1]:.2f}], y = [{y[0]:.2f}, {y[1]:.2f}] }}\n"


def _scene(name: str, regions: list[str], start: tuple[float, float], spec: str, horizon: int, dt: float = 1.0,
           arena: tuple[float, float, float, float] = (0.0, 20.0, 0.0, 20.0), a_max: float = 1.0,
           v_max: float = 3.0, rho: float = 0.2) -> Scenario:
    x0, x1, y0, y1 = arena
    text = (f'name = "{name}"\ndt = {dt}\nhorizon = {horizon * dt}\nrho = {rho}\nsafety_radius = 0.3\n'
            f"workspace = {{ x = [{x0}, {x1}], y = [{y0}, {y1}] }}\n\n" + "\n".join(regions)
            + f'\n[dynamics]\nmodel = "flat_unicycle"\na_max = {a_max}\nv_max = {v_max}\n\n'
            f'[robot]\nradius = 0.05\naxle = 0.02\n\n'
            f'[[agents]]\nid = "1"\nstart = [{start[0]:.2f}, {start[1]:.2f}, 0.0, 0.0]\nspec = "{spec}"\n')
    return parse_scenario(text, name)


def _square(r: random.Random, side: float, lo: float = 1.0,
            hi: float = 19.0) -> tuple[tuple[float, float], tuple[float, float]]:
    x, y = r.uniform(lo, hi - side), r.uniform(lo, hi - side)
    return (x, x + side), (y, y + side)


def pairs(seed: int, horizon: int) -> Scenario:
    r = random.Random(seed)
    regions = [_box("obs", (8.0, 12.0), (8.0, 12.0))]
    parts = []
    for i in range(1, 6):
        for t in ("a", "b"):
            while True:
                x, y = _square(r, 1.5)
                if x[1] < 7.5 or x[0] > 12.5 or y[1] < 7.5 or y[0] > 12.5:
                    break
            regions.append(_box(f"{t}{i}", x, y))
        parts.append(f"(F a{i} | F b{i})")
    return _scene(f"pairs s{seed} H={horizon}", regions, (1.0, 1.0), "G !obs & " + " & ".join(parts), horizon)


def keys(seed: int, horizon: int) -> Scenario:
    r = random.Random(seed)
    gx = r.uniform(15.0, 17.0)
    regions = [_box("goal", (gx, gx + 2.0), (15.0, 17.0)), _box("wall", (9.0, 10.0), (0.0, r.uniform(10.0, 14.0))),
               _box("door1", (gx - 1.5, gx + 3.0), (12.0, 13.5)), _box("door2", (gx - 4.0, gx - 2.0), (13.0, 19.0))]
    corners = ((r.uniform(1.0, 6.5), r.uniform(1.0, 6.5)), (r.uniform(11.0, 17.0), r.uniform(1.0, 6.0)))
    for i, (x, y) in enumerate(corners, 1):
        regions.append(_box(f"key{i}", (x, x + 1.5), (y, y + 1.5)))
    spec = "(!door1 U key1) & (!door2 U key2) & F goal & G !wall"
    return _scene(f"keys s{seed} H={horizon}", regions, (1.0, 10.0), spec, horizon)


def hold(seed: int, horizon: int) -> Scenario:
    r = random.Random(seed)
    regions = [_box("obs", (7.0, 11.0), (6.0, 12.0))]
    for name in ("t1", "t2"):
        x, y = _square(r, 2.5, 2.0, 18.0)
        regions.append(_box(name, x, y))
    gy = r.uniform(1.0, 4.0)
    regions.append(_box("goal", (16.0, 18.5), (gy, gy + 2.5)))
    spec = "F ((G[0,5] t1 | G[0,5] t2) & F goal) & G !obs"
    return _scene(f"hold s{seed} H={horizon}", regions, (1.0, 18.0), spec, horizon)


def stones(seed: int, horizon: int) -> Scenario:
    r = random.Random(seed)
    x, y = 1.0, 1.0
    regions, names = [], []
    for i in range(1, 16):
        regions.append(_box(f"s{i}", (x, x + 2.0), (y, y + 2.0)))
        names.append(f"s{i}")
        if r.random() < 0.5:
            x = min(x + 1.2, 17.5)
        else:
            y = min(y + 1.2, 17.5)
    spec = f"G ({' | '.join(names)}) & F s15"
    return _scene(f"stones s{seed} H={horizon}", regions, (2.0, 2.0), spec, horizon)


def tight(seed: int, horizon: int) -> Scenario:
    r = random.Random(seed)
    gy = r.uniform(12.0, 17.0)
    regions = [_box("obs", (7.0, 11.0), (r.uniform(3.0, 6.0), r.uniform(13.0, 16.0))),
               _box("goal", (15.5, 18.0), (gy, gy + 2.0))]
    return _scene(f"tight s{seed} H={horizon}", regions, (1.0, r.uniform(2.0, 8.0)), "G !obs & F goal", horizon)


BUILDERS: dict[str, Callable[[int, int], Scenario]] = {"pairs": pairs, "keys": keys, "hold": hold, "stones": stones,
                                                      "tight": tight}


def shortest_feasible(seed: int, feasible: Callable[[Scenario], bool], longest: int = 40) -> int | None:
    """The shortest horizon at which the ``tight`` scene of ``seed`` is feasible (by ``feasible``)."""
    for h in range(4, longest + 1):
        if feasible(tight(seed, h)):
            return h
    return None


def family_scenes(family: str, seeds: int, feasible: Callable[[Scenario], bool] | None = None
                  ) -> dict[str, list[Scenario]]:
    """The seeded instances of a family at each of its horizons, by a label of the horizon (``tight``:
    one step short of the shortest feasible horizon, "infeasible", and that one, "shortest")."""
    if family != "tight":
        return {f"H={h}": [BUILDERS[family](seed, h) for seed in range(seeds)] for h in HORIZONS[family]}
    out: dict[str, list[Scenario]] = {"infeasible": [], "shortest": []}
    for seed in range(seeds):
        shortest = shortest_feasible(seed, feasible) if feasible is not None else None
        if shortest is not None and shortest > 4:
            out["infeasible"].append(tight(seed, shortest - 1))
            out["shortest"].append(tight(seed, shortest))
    return out


def random_scene(seed: int) -> Scenario:
    """One random scene (the templates above, H = 12, dt = 0.5)."""
    r = random.Random(seed)

    def box(name: str) -> str:
        cx, cy, w, h = r.uniform(-8, 8), r.uniform(-4, 4), r.uniform(1, 4), r.uniform(1, 4)
        x = (max(-10.0, cx - w / 2), min(10.0, cx + w / 2))
        y = (max(-5.0, cy - h / 2), min(5.0, cy + h / 2))
        return _box(name, x, y)

    regions = [box(n) for n in ("obs", "obs2", "goal", "alt")]
    spec = RANDOM_TEMPLATES[seed % len(RANDOM_TEMPLATES)]
    return _scene(f"random s{seed}", regions, (r.uniform(-9, -5), r.uniform(-4, 4)), spec, 12, dt=0.5,
                  arena=(-10.0, 10.0, -5.0, 5.0), a_max=2.0, v_max=3.0, rho=0.3)


def only_and_always(spec: str) -> bool:
    """A spec with only ``&``, ``!`` and ``G`` (Thm. 4.8's fragment)."""
    return not any(op in spec for op in ("|", "F", " U"))


# ---------------------------------------------------------------------- the benchmark (mtlplan bench single)
#: the full encoding's HiGHS MIP options: the planner's tuned ones (agent.planner FULL_MIP_OPTIONS, chosen on
#: the phi1/phi2 scenes and on family layout seeds 100-109, not on the cases measured here, seeds 0..N-1) and
#: HiGHS's defaults; the better time of the two counts
FULL_VARIANTS = ("tuned", "defaults")
#: the lazy planners measured: the default (fast mode and its portfolio) and fast mode with --improve
LAZY_VARIANTS = {"fast": False, "improved": True}
#: the time limit of the untimed warm-up plan of each instance (:func:`compare`)
WARM_UP_S = 0.2


@dataclass
class Run:
    status: str
    cost: float
    cpu_s: float
    method: str
    optimal: bool


def at_highs_defaults(planner: AgentPlanner) -> None:
    """The full encoding's MILP of ``planner`` at HiGHS's defaults instead of the tuned options (the bench's
    second option set)."""
    planner._problem.settings = replace(planner._problem.settings, highs_mip_options=())


def plan_once(scenario: Scenario, encoding: Encoding, seed: int, limit: float, defaults: bool = False,
              improve: bool = False) -> Run:
    """One fresh planner on ``scenario``; CPU seconds of this process (HiGHS runs single-threaded here)."""
    agent = scenario.agents[0]
    planner = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions,
                           scenario.horizon, scenario.rho, agent.cost_weights,
                           PlannerOptions(encoding=encoding, seed=seed, time_limit_s=limit, improve=improve),
                           workspace=scenario.workspace)
    if defaults:
        at_highs_defaults(planner)
    t0 = time.process_time()
    result = planner.plan()
    return Run(result.status, result.cost, time.process_time() - t0, result.method, result.optimal)


def _gap(lazy: Run, full: Run) -> float | None:
    """The lazy plan's cost over the full optimum - 1, in % (absolute x 100 at a zero optimum)."""
    if lazy.status != "feasible" or full.status != "feasible":
        return None
    return 100 * (lazy.cost / full.cost - 1) if full.cost > 1e-9 else 100 * (lazy.cost - full.cost)


def compare(scenario: Scenario, seeds: int, repeats: int, limit: float, turn: int = 0) -> dict:
    """Per HiGHS seed: ``repeats`` runs of each lazy variant and of the full encoding at both option sets
    (the better median counts), in an order rotated per seed and ``turn`` (the instance: as ``bench
    single``, no method always runs first, also with one seed); medians over seeds; the gap of the last
    lazy plans to the full optimum.
    A short untimed plan first (as ``bench single``'s warm-up): first-call costs (the scene's sets,
    numpy, HiGHS) fell on whichever ran first (the first of three default plans: hold H = 14 seed 0 27 ms,
    then 16 and 15; keys H = 20 800 ms, then 755 and 762)."""
    plan_once(scenario, "lazy", 0, min(limit, WARM_UP_S))
    times: dict[str, list[float]] = {m: [] for m in (*LAZY_VARIANTS, "full")}
    last: dict[str, Run] = {}
    runners: list[tuple[str, Callable[[int], Run]]] = [
        *((name, lambda seed, improve=improve: plan_once(scenario, "lazy", seed, limit, improve=improve))
          for name, improve in LAZY_VARIANTS.items()),
        *((variant, lambda seed, variant=variant: plan_once(scenario, "full", seed, limit, variant == "defaults"))
          for variant in FULL_VARIANTS)]
    for seed in range(seeds):
        measured: dict[str, tuple[float, Run]] = {}
        first = (seed + turn) % len(runners)
        for name, runner in runners[first:] + runners[:first]:
            runs = [runner(seed) for _ in range(repeats)]
            measured[name] = (statistics.median(r.cpu_s for r in runs), runs[-1])
        for name in LAZY_VARIANTS:
            times[name].append(measured[name][0])
            last[name] = measured[name][1]
        best_t, last["full"] = min((measured[v] for v in FULL_VARIANTS), key=lambda v: v[0])
        times["full"].append(best_t)
    return {"name": scenario.name, "runs": last, "times": {m: statistics.median(t) for m, t in times.items()},
            "gaps": {m: _gap(last[m], last["full"]) for m in LAZY_VARIANTS}}


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def _fmt_gap(gap: float | None) -> str:
    return "-" if gap is None else f"{gap:+.1f}"


def run_families(families: list[str], instances: int, seeds: int, repeats: int, limit: float) -> int:
    """``mtlplan bench single --family ...``: one line per instance and a summary per family and horizon."""
    print(f"{'instance':<20} {'fast ms':>9} {'impr. ms':>9} {'full ms':>9} {'full cost':>10} {'gap fast':>8} "
          f"{'gap impr':>8}  statuses fast/improved/full, methods fast/improved")
    for family in families:
        feasible = (lambda s: plan_once(s, "full", 0, limit).status == "feasible") if family == "tight" else None
        for which, scenes in family_scenes(family, instances, feasible).items():
            rows = [compare(s, seeds, repeats, limit, turn) for turn, s in enumerate(scenes)]
            for row in rows:
                runs, t = row["runs"], row["times"]
                print(f"{row['name']:<20} {1000 * t['fast']:9.1f} {1000 * t['improved']:9.1f} {1000 * t['full']:9.1f} "
                      f"{runs['full'].cost:10.3f} {_fmt_gap(row['gaps']['fast']):>8} "
                      f"{_fmt_gap(row['gaps']['improved']):>8}  {runs['fast'].status}/{runs['improved'].status}/"
                      f"{runs['full'].status}, {runs['fast'].method}/{runs['improved'].method}", flush=True)
            if not rows:
                continue
            medians = {m: 1000 * statistics.median(r["times"][m] for r in rows) for m in ("fast", "improved", "full")}
            gaps = {m: [r["gaps"][m] for r in rows if r["gaps"][m] is not None] for m in LAZY_VARIANTS}
            worst = {m: f"{max(g):+.1f} %" if g else "-" for m, g in gaps.items()}
            print(f"  {family} {which}: median ms fast {medians['fast']:.1f}, improved {medians['improved']:.1f}, "
                  f"full {medians['full']:.1f}; gap max fast {worst['fast']}, improved {worst['improved']}", flush=True)
    print("(CPU ms of this process, medians over HiGHS seeds of the per-seed median of --repeats runs, every method "
          "the same runs, after an untimed warm-up plan; full: the better of HiGHS defaults and the tuned options, "
          "tuned on phi1/phi2 and family seeds 100-109, not on these cases; gap = cost / full cost - 1, against a "
          "full plan that timed out too when it did)")
    return 0


def run_random(count: int, limit: float) -> int:
    """``mtlplan bench single --random N``: each lazy variant's gap to the full optimum over N seeded scenes."""
    gaps: dict[str, list[float]] = {m: [] for m in LAZY_VARIANTS}
    fragment: dict[str, list[float]] = {m: [] for m in LAZY_VARIANTS}
    proven = dict.fromkeys(LAZY_VARIANTS, 0)  # fragment plans that say optimal: true
    by_method: dict[str, dict[str, list[float]]] = {m: {} for m in LAZY_VARIANTS}
    agree = dict.fromkeys(LAZY_VARIANTS, 0)
    times: dict[str, float] = dict.fromkeys((*LAZY_VARIANTS, "full"), 0.0)
    for seed in range(count):
        scene = random_scene(seed)
        full = plan_once(scene, "full", 0, limit)
        times["full"] += full.cpu_s
        spec_text = scene.agents[0].spec_text
        assert spec_text is not None, "a random scene's agent has a spec"
        for name, improve in LAZY_VARIANTS.items():
            lazy = plan_once(scene, "lazy", 0, limit, improve=improve)
            times[name] += lazy.cpu_s
            agree[name] += lazy.status == full.status
            gap = _gap(lazy, full)
            if gap is None:
                continue
            gaps[name].append(gap)
            by_method[name].setdefault(lazy.method, []).append(gap)
            if only_and_always(spec_text):
                fragment[name].append(gap)
                proven[name] += lazy.optimal
    print(f"random scenes: {count}; CPU s in all: " + ", ".join(f"{m} {t:.1f}" for m, t in times.items()))
    for name in LAZY_VARIANTS:
        g = gaps[name]
        print(f"{name}: same status as full {agree[name]}, both feasible {len(g)}")
        if g:
            print(f"  gap % (lazy/full optimum - 1): median {statistics.median(g):+.2f}, p99 {_pct(g, 0.99):+.2f}, "
                  f"max {max(g):+.2f}; above 2 %: {sum(x > 2 for x in g)}, above 10 %: {sum(x > 10 for x in g)}")
            print("  by method: " + ", ".join(f"{m} {len(v)} (max {max(v):+.2f} %)"
                                              for m, v in sorted(by_method[name].items())))
        if fragment[name]:
            f = fragment[name]
            print(f"  '&'/'G'-only specs: {len(f)}, max gap {max(f):+.2f} %, "
                  f"equal within 0.01 %: {sum(abs(x) <= 1e-2 for x in f)}, proven optimal: {proven[name]}")
    return 0
