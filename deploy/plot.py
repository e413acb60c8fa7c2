"""Drawing a run record like the dissertation's Figs. 6.3-6.6 (matplotlib, Agg backend).

Left: the workspace with the regions (unsafe red, goal green, waypoints violet,
others grey), each with its rho-margin outline (dashed: shrunk for sets to
reach, bloated for sets to avoid), regions that moved or vanished shown faded
at their earlier places, and every agent's dense path (the executed motion
at every physics sub-step for a run, the planned continuous motion for a
plan; the sample path where the record has no dense one) as a line, the
planned samples as dots, time labels along each path, a cyan ``*`` at the
start, a yellow ``*`` at the end and a red ``x`` at every contact; the legend
names every mark.  Right, top: for each agent, the time intervals it spent
inside each region, with the region changes as dashed lines.  Right, bottom:
per-step re-planning latency of every agent (when the record has it).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from spec.errors import MtlplanError
from spec.geometry import Polytope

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


def _points(values: Any) -> np.ndarray:
    """``[[x, y] or None, ...]`` -> ``(N, 2)`` floats, NaN where a value is missing (a gap in the line)."""
    rows = [[np.nan, np.nan] if v is None else list(v)[:2] for v in (values or [])]
    return np.asarray(rows, dtype=float).reshape(-1, 2)


#: seconds between two time labels along a path
LABEL_EVERY_S = 5.0


def _time_labels(ax: Any, path: np.ndarray, per_step: int, dt: float, colour: Any) -> None:
    """Label the path's position every LABEL_EVERY_S seconds (samples ``j`` at ``j dt / per_step``)."""
    every = max(1, round(LABEL_EVERY_S / dt * per_step))
    for j in range(every, len(path), every):
        if np.all(np.isfinite(path[j])):
            ax.plot(*path[j], "|", color=colour, ms=6, mew=1.2)
            ax.annotate(f"{j * dt / per_step:g}s", path[j], textcoords="offset points", xytext=(3, -8),
                        fontsize=6, color=colour)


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
    return [(int(h["step"]),
             {n: _polytope(p, f"regions_history step {h['step']} {n}") for n, p in h["regions"].items()})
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
    cmap = plt.get_cmap("tab10" if len(agents) <= 10 else "tab20")
    colours = 10 if len(agents) <= 10 else 20
    paths = {}
    for i, (agent_id, data) in enumerate(agents.items()):
        outputs = _points(data.get("outputs"))
        if not len(outputs) or not np.isfinite(outputs).any():
            continue
        paths[agent_id] = outputs
        colour = cmap(i % colours)
        dense = data.get("dense") or {}
        per_step = int(dense.get("per_step", 1))
        line = _points(dense["outputs"]) if dense.get("outputs") else outputs
        samples = _points(data["planned_outputs"]) if data.get("planned_outputs") else outputs
        ax.plot(line[:, 0], line[:, 1], "-", lw=1.1, color=colour, label=f"agent {agent_id}")
        ax.plot(samples[:, 0], samples[:, 1], "o", ms=2.2, color=colour, alpha=0.7)
        _time_labels(ax, line, per_step if dense.get("outputs") else 1, dt, colour)
        known = outputs[np.all(np.isfinite(outputs), axis=1)]
        ax.plot(*known[0], "*", color="cyan", ms=11, mec="k", mew=0.4)
        ax.plot(*known[-1], "*", color="yellow", ms=11, mec="k", mew=0.4)
        ax.annotate(agent_id, known[0], textcoords="offset points", xytext=(-10, 4), fontsize=8)
    for contact in record.get("contacts") or []:
        ax.plot(contact["x"], contact["y"], "x", color="red", ms=9, mew=2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    group = record.get("group") or {}
    title = f"{record.get('name', 'run')}"
    if group.get("spec"):
        title += f"   group: {group['spec']}"
    ax.set_title(title, fontsize=9)
    if paths:
        handles, _ = ax.get_legend_handles_labels()
        marks = [
            Line2D([], [], color="k", lw=1.1, label="path (executed, every physics sub-step)"
                   if any(d.get("dense") for d in agents.values()) else "path"),
            Line2D([], [], color="k", marker="o", ls="", ms=3, label="planned samples"),
            Line2D([], [], color="k", marker="|", ls="", ms=6, label=f"time label (every {LABEL_EVERY_S:g} s)"),
            Line2D([], [], color="cyan", marker="*", ls="", ms=10, mec="k", label="start"),
            Line2D([], [], color="yellow", marker="*", ls="", ms=10, mec="k", label="end"),
            Line2D([], [], color="grey", ls="--", lw=0.8, label=f"rho = {rho:g} m margin"),
            Line2D([], [], color="grey", ls=":", lw=0.8, label="region before it changed"),
        ]
        if record.get("contacts"):
            marks.append(Line2D([], [], color="red", marker="x", ls="", ms=8, mew=2, label="contact"))
        ax.legend(handles=handles + marks, fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.12),
                  ncol=4, framealpha=0.8)  # below the map: no region hidden behind it

    ax_t = fig.add_subplot(grid[0, 1])
    names = sorted({n for _, regs in history for n in regs})
    rows = []
    for agent_id, outputs in paths.items():
        for name in names:
            inside = np.zeros(len(outputs), dtype=bool)  # NaN rows (no sample) count as outside
            for j, (step, regions) in enumerate(history):
                end = history[j + 1][0] if j + 1 < len(history) else len(outputs)
                if name in regions:
                    seg = slice(step, min(end, len(outputs)))
                    inside[seg] = np.asarray(regions[name].contains(outputs[seg, :2]))
            runs = _intervals(inside)
            if runs:
                rows.append((f"{agent_id}: {name}", name, runs))
    for r, (_, name, runs) in enumerate(rows):
        ax_t.broken_barh([(a * dt, (b - a) * dt + dt * 0.5) for a, b in runs], (r - 0.35, 0.7), color=_colour(name))
    ax_t.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=7)
    ax_t.set_xlabel("time (s)")
    ax_t.set_title("time inside each region", fontsize=9)
    ax_t.grid(axis="x", alpha=0.3)
    changes = [float(e["step"]) * dt for e in record.get("events") or [] if e.get("kind") == "regions_changed"]
    for when in changes:
        ax_t.axvline(when, color="k", lw=0.6, ls="--")
    if changes:
        ax_t.legend(handles=[Line2D([], [], color="k", lw=0.6, ls="--",
                                    label="region change at " + ", ".join(f"{w:g} s" for w in changes))],
                    fontsize=6, loc="lower right")

    if latencies:
        ax_l = fig.add_subplot(grid[1, 1])
        for i, (agent_id, values) in enumerate(latencies.items()):
            steps = [k for k, v in enumerate(values) if v is not None]
            ax_l.plot([k * dt for k in steps], [values[k] * 1000 for k in steps], ".-", lw=0.8, ms=3,
                      color=cmap(i % colours), label=agent_id)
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
