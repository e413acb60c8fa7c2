"""Drawing a run record like the dissertation's Figs. 6.3-6.6 (matplotlib, Agg backend).

Left: the workspace with the regions (unsafe red, goal green, waypoints violet,
others grey), each with its rho-margin outline (dashed: shrunk for sets to
reach, bloated for sets to avoid), regions that moved or vanished shown faded
at their earlier places, and every agent's executed path with an ``o`` per
sample, a cyan ``*`` at the start and a yellow ``*`` at the end.  Right, top:
for each agent, the time intervals it spent inside each region.  Right,
bottom: per-step re-planning latency of every agent (when the record has it).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from spec.errors import MtlplanError  # noqa: E402
from spec.geometry import Polytope  # noqa: E402

UNSAFE_WORDS = ("unsafe", "obstacle", "block")


def _colour(name: str) -> str:
    lowered = name.lower()
    if any(word in lowered for word in UNSAFE_WORDS):
        return "tab:red"
    if "goal" in lowered:
        return "tab:green"
    if lowered.startswith("wp") or "waypoint" in lowered:
        return "darkviolet"
    return "grey"


def _is_unsafe(name: str) -> bool:
    return _colour(name) == "tab:red"


def _polytope(data: Mapping[str, Any], where: str) -> Polytope:
    try:
        return Polytope.from_dict(data)
    except (MtlplanError, KeyError, TypeError, ValueError) as exc:
        raise MtlplanError(f"record: {where} is not a polytope ({exc})") from None


def _same(a: Polytope, b: Polytope) -> bool:
    return a.A.shape == b.A.shape and np.allclose(a.A, b.A) and np.allclose(a.b, b.b)


def _draw_region(ax: Any, name: str, poly: Polytope, rho: float, faded: bool = False, label: str = "") -> None:
    if poly.dim != 2:
        return
    verts = poly.vertices()
    colour = _colour(name)
    ax.fill(verts[:, 0], verts[:, 1], color=colour, alpha=0.08 if faded else 0.3, lw=0)
    ax.plot(*np.vstack([verts, verts[:1]]).T, color=colour, lw=0.8, alpha=0.4 if faded else 1.0,
            ls=":" if faded else "-")
    if not faded and rho > 0:
        try:
            margin = poly.bloat(rho) if _is_unsafe(name) else poly.shrink(rho)
            mv = margin.vertices()
            ax.plot(*np.vstack([mv, mv[:1]]).T, color=colour, lw=0.6, ls="--")
        except MtlplanError:
            pass  # a set thinner than 2 rho has no shrunk outline
    centre = verts.mean(axis=0)
    ax.text(centre[0], centre[1], label or name, ha="center", va="center", fontsize=7 if faded else 8,
            color=colour, alpha=0.6 if faded else 1.0)


def _intervals(inside: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a boolean vector as (first, last) step pairs."""
    runs, start = [], None
    for k, flag in enumerate(inside):
        if flag and start is None:
            start = k
        if not flag and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(inside) - 1))
    return runs


def _regions_at(record: Mapping[str, Any]) -> list[tuple[int, dict[str, Polytope]]]:
    history = record.get("regions_history") or [{"step": 0, "regions": record.get("regions", {})}]
    return [(int(h["step"]), {n: _polytope(p, f"regions_history step {h['step']} {n}") for n, p in h["regions"].items()})
            for h in history]


def plot_record(record: Mapping[str, Any], out: Path) -> Path:
    """Draw ``record`` (a run record dict) to the PNG file ``out``."""
    agents = record.get("agents")
    if not isinstance(agents, Mapping) or not agents:
        raise MtlplanError("record: no agents to draw")
    dt = float(record.get("dt", 1.0))
    rho = float(record.get("rho", 0.0))
    history = _regions_at(record)
    final_regions = history[-1][1]
    latencies = record.get("latencies") or {}

    fig = plt.figure(figsize=(13, 6.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.6, 1), height_ratios=(1, 1) if latencies else (1, 0.01))
    ax = fig.add_subplot(grid[:, 0])
    for j, (_, regions) in enumerate(history[:-1]):
        until = history[j + 1][0] * dt
        for name, poly in regions.items():
            final = final_regions.get(name)
            if final is None or final.A.shape != poly.A.shape or not np.allclose(final.b, poly.b) \
                    or not np.allclose(final.A, poly.A):
                _draw_region(ax, name, poly, rho, faded=True, label=f"{name}\nuntil {until:g} s")
    for name, poly in final_regions.items():
        since = next((s for s, regs in history if name in regs and _same(regs[name], poly)), 0)
        _draw_region(ax, name, poly, rho, label=name if since == 0 else f"{name}\nfrom {since * dt:g} s")
    workspace = record.get("workspace")
    if workspace:
        wv = _polytope(workspace, "workspace").vertices()
        ax.set_xlim(wv[:, 0].min(), wv[:, 0].max())
        ax.set_ylim(wv[:, 1].min(), wv[:, 1].max())
    cmap = plt.get_cmap("tab10")
    paths = {}
    for i, (agent_id, data) in enumerate(agents.items()):
        outputs = np.asarray(data["outputs"], dtype=float).reshape(-1, 2)
        if not len(outputs):
            continue
        paths[agent_id] = outputs
        colour = cmap(i % 10)
        ax.plot(outputs[:, 0], outputs[:, 1], "-o", ms=2.5, lw=1, color=colour, label=f"agent {agent_id}")
        ax.plot(*outputs[0, :2], "*", color="cyan", ms=11, mec="k", mew=0.4)
        ax.plot(*outputs[-1, :2], "*", color="yellow", ms=11, mec="k", mew=0.4)
        ax.annotate(agent_id, outputs[0, :2], textcoords="offset points", xytext=(-10, 4), fontsize=8)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    group = record.get("group") or {}
    title = f"{record.get('name', 'run')}"
    if group.get("spec"):
        title += f"   group: {group['spec']}"
    ax.set_title(title, fontsize=9)
    if paths:
        ax.legend(fontsize=7, loc="best")

    ax_t = fig.add_subplot(grid[0, 1])
    names = sorted({n for _, regs in history for n in regs})
    rows = []
    for agent_id, outputs in paths.items():
        for name in names:
            inside = np.zeros(len(outputs), dtype=bool)
            for j, (step, regions) in enumerate(history):
                end = history[j + 1][0] if j + 1 < len(history) else len(outputs)
                if name in regions:
                    seg = slice(step, min(end, len(outputs)))
                    inside[seg] = np.asarray(regions[name].contains(outputs[seg, :2]))
            runs = _intervals(inside)
            if runs:
                rows.append((f"{agent_id}: {name}", name, runs))
    for r, (label, name, runs) in enumerate(rows):
        ax_t.broken_barh([(a * dt, (b - a) * dt + dt * 0.5) for a, b in runs], (r - 0.35, 0.7), color=_colour(name))
    ax_t.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=7)
    ax_t.set_xlabel("time (s)")
    ax_t.set_title("time inside each region", fontsize=9)
    ax_t.grid(axis="x", alpha=0.3)
    for event in record.get("events") or []:
        if event.get("kind") == "regions_changed":
            ax_t.axvline(float(event["step"]) * dt, color="k", lw=0.6, ls="--")

    if latencies:
        ax_l = fig.add_subplot(grid[1, 1])
        for i, (agent_id, values) in enumerate(latencies.items()):
            steps = [k for k, v in enumerate(values) if v is not None]
            ax_l.plot([k * dt for k in steps], [values[k] * 1000 for k in steps], ".-", lw=0.8, ms=3,
                      color=cmap(i % 10), label=agent_id)
        ax_l.set_xlabel("time (s)")
        ax_l.set_ylabel("re-plan latency (ms)")
        ax_l.set_yscale("log")
        ax_l.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
