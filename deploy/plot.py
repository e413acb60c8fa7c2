"""Drawing a run record like the dissertation's Figs. 6.3-6.6 (matplotlib, Agg backend).

Left: the workspace with the regions (unsafe red, goal green, waypoints violet,
others grey), each with its rho-margin outline (dashed: shrunk for sets to
reach, bloated for sets to avoid), regions that moved or vanished shown faded
at their earlier places, and every agent's dense path (the executed motion
at every physics sub-step for a run, the planned continuous motion for a
plan; the sample path where the record has no dense one) as a line, the
planned samples as dots, time labels along each path, a cyan ``*`` at the
start, a yellow ``*`` at the end, the agent's id at both ends and a red ``x``
at every contact; the legend, below the map (never over it), names every mark
and, up to :data:`DETAIL_AGENTS` agents, every agent.  Right, top: for each
agent, the time intervals it spent inside each region, with the region
changes as dashed lines.  Right, bottom: per-step re-planning latency of every
agent (when the record has it).  Past :data:`DETAIL_AGENTS` agents both
panels are grouped so that 100 agents stay legible: the number of agents
inside each region over time, and the latency's median, 90th percentile and
range over the agents.
"""
from __future__ import annotations

import re
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patheffects
from matplotlib.lines import Line2D

from spec.errors import MtlplanError
from spec.geometry import Polytope

UNSAFE_WORDS = ("unsafe", "obstacle", "block")
#: up to this many agents: one legend entry, time labels, time-panel rows and latency line per agent
DETAIL_AGENTS = 12
#: a title longer than this many characters per line is wrapped, to at most TITLE_LINES lines
TITLE_WIDTH = 80
TITLE_LINES = 3


def agent_colours(n: int) -> list[Any]:
    """``n`` colours, all different: tab10 up to 10, tab20 (its 10 dark, then its 10 light) up to 20,
    else the turbo map at golden-ratio steps (neighbouring ids, often neighbouring robots, far apart)."""
    if n <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(n)]
    if n <= 20:
        tab20 = plt.get_cmap("tab20")
        return [tab20(2 * i) for i in range(10)] + [tab20(2 * i + 1) for i in range(n - 10)]
    turbo = plt.get_cmap("turbo")
    return [turbo(0.05 + 0.9 * ((i * 0.6180339887) % 1.0)) for i in range(n)]


def _natural(name: str) -> list[Any]:
    """Sort key that puts ``wp2`` before ``wp10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def _title(text: str) -> str:
    """``text`` with its white space collapsed, wrapped to TITLE_WIDTH, cut after TITLE_LINES lines."""
    lines = textwrap.wrap(" ".join(text.split()), TITLE_WIDTH)
    if len(lines) > TITLE_LINES:
        lines = lines[:TITLE_LINES]
        lines[-1] = lines[-1][: TITLE_WIDTH - 2] + " …"
    return "\n".join(lines)


def _colour(name: str) -> str:
    lowered = name.lower()
    if any(word in lowered for word in UNSAFE_WORDS) or lowered.startswith("obs"):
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


def _draw_region(ax: Any, name: str, poly: Polytope, rho: float, faded: bool = False, label: str = "",
                 size: float = 8) -> None:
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
    ax.text(centre[0], centre[1], label or name, ha="center", va="center", fontsize=size - 1 if faded else size,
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


def _inside(history: list[tuple[int, dict[str, Polytope]]], name: str, outputs: np.ndarray) -> np.ndarray:
    """Per sample: is the output inside region ``name`` as it was at that step (NaN rows: outside)."""
    inside = np.zeros(len(outputs), dtype=bool)
    for j, (step, regions) in enumerate(history):
        end = history[j + 1][0] if j + 1 < len(history) else len(outputs)
        if name in regions:
            seg = slice(step, min(end, len(outputs)))
            inside[seg] = np.asarray(regions[name].contains(outputs[seg, :2]))
    return inside


def _time_rows(ax: Any, inside_of: Mapping[str, Mapping[str, np.ndarray]], dt: float) -> None:
    """One row per (agent, region) that the agent entered: bars over the intervals spent inside."""
    rows = [(f"{agent_id}: {name}", name, runs) for agent_id, by_name in inside_of.items()
            for name, inside in by_name.items() if (runs := _intervals(inside))]
    for r, (_, name, runs) in enumerate(rows):
        ax.broken_barh([(a * dt, (b - a) * dt + dt * 0.5) for a, b in runs], (r - 0.35, 0.7), color=_colour(name))
    ax.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=7)
    ax.set_title("time inside each region", fontsize=9)


def _time_counts(fig: Any, ax: Any, inside_of: Mapping[str, Mapping[str, np.ndarray]], names: list[str],
                 dt: float) -> None:
    """One row per region some agent entered: how many agents are inside it at each sample (a heat strip)."""
    steps = max((len(v) for by_name in inside_of.values() for v in by_name.values()), default=1)
    counts = np.zeros((len(names), steps))
    for by_name in inside_of.values():
        for r, name in enumerate(names):
            counts[r, : len(by_name[name])] += by_name[name]
    entered = counts.max(axis=1) > 0
    skipped = [n for n, e in zip(names, entered) if not e]
    names, counts = [n for n, e in zip(names, entered) if e], counts[entered]
    image = ax.imshow(counts, aspect="auto", interpolation="nearest", cmap="viridis",
                      extent=(-dt / 2, (steps - 0.5) * dt, len(names) - 0.5, -0.5))
    ax.set_yticks(range(len(names)), [f"{n} (max {int(c.max())})" for n, c in zip(names, counts)], fontsize=7)
    for label, name in zip(ax.get_yticklabels(), names):
        label.set_color(_colour(name))
    fig.colorbar(image, ax=ax, pad=0.01, fraction=0.05).set_label("agents inside", fontsize=7)
    ax.set_title(f"agents inside each region ({len(inside_of)} agents"
                 + (f"; {len(skipped)} regions nobody entered not shown)" if skipped else ")"), fontsize=9)


def _latency_spread(ax: Any, latencies: Mapping[str, Any], dt: float) -> None:
    """Re-plan latency over the agents per step: median and 90th percentile lines, min-max band."""
    width = max((len(v) for v in latencies.values()), default=0)
    table = np.full((len(latencies), width), np.nan)
    for i, values in enumerate(latencies.values()):
        table[i, : len(values)] = [np.nan if v is None else 1000 * float(v) for v in values]
    seen = np.isfinite(table).any(axis=0)
    if not seen.any():
        return
    t = np.flatnonzero(seen) * dt
    part = table[:, seen]
    ax.fill_between(t, np.nanmin(part, axis=0), np.nanmax(part, axis=0), color="tab:blue", alpha=0.2,
                    lw=0, label="min to max over agents")
    ax.plot(t, np.nanpercentile(part, 90, axis=0), "-", color="tab:orange", lw=0.9, label="90th percentile")
    ax.plot(t, np.nanmedian(part, axis=0), "-", color="tab:blue", lw=1.1, label="median")
    ax.legend(fontsize=6.5, loc="upper right")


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

    detailed = len(agents) <= DETAIL_AGENTS
    workspace = record.get("workspace")
    wv = _polytope(workspace, "workspace").vertices() if workspace else None
    tall = 1.0 if wv is None else float(np.ptp(wv[:, 1]) / max(np.ptp(wv[:, 0]), 1e-9))
    fig = plt.figure(figsize=(13, float(np.clip(6.0 * tall + 1.5, 7.5, 26.0))))  # a tall arena gets a tall page
    grid = fig.add_gridspec(2, 2, width_ratios=(1.6, 1), height_ratios=(1, 1) if latencies else (1, 0.01))
    ax = fig.add_subplot(grid[:, 0])
    for j, (_, regions) in enumerate(history[:-1]):
        until = history[j + 1][0] * dt
        for name, poly in regions.items():
            final = final_regions.get(name)
            if final is None or final.A.shape != poly.A.shape or not np.allclose(final.b, poly.b) \
                    or not np.allclose(final.A, poly.A):
                _draw_region(ax, name, poly, rho, faded=True, label=f"{name}\nuntil {until:g} s")
    label_size = 8 if len(final_regions) <= 20 else 6
    for name, poly in final_regions.items():
        since = next((s for s, regs in history if name in regs and _same(regs[name], poly)), 0)
        _draw_region(ax, name, poly, rho, label=name if since == 0 else f"{name}\nfrom {since * dt:g} s",
                     size=label_size)
    if wv is not None:
        ax.set_xlim(wv[:, 0].min(), wv[:, 0].max())
        ax.set_ylim(wv[:, 1].min(), wv[:, 1].max())
    colour_of = dict(zip(agents, agent_colours(len(agents))))
    id_size = 8 if len(agents) <= 20 else 5.5
    outline = [patheffects.withStroke(linewidth=2, foreground="white")]
    paths = {}
    for agent_id, data in agents.items():
        outputs = _points(data.get("outputs"))
        if not len(outputs) or not np.isfinite(outputs).any():
            continue
        paths[agent_id] = outputs
        colour = colour_of[agent_id]
        dense = data.get("dense") or {}
        per_step = int(dense.get("per_step", 1))
        line = _points(dense["outputs"]) if dense.get("outputs") else outputs
        samples = _points(data["planned_outputs"]) if data.get("planned_outputs") else outputs
        ax.plot(line[:, 0], line[:, 1], "-", lw=1.1 if detailed else 0.8, color=colour, label=f"agent {agent_id}")
        ax.plot(samples[:, 0], samples[:, 1], "o", ms=2.2 if detailed else 1.2, color=colour, alpha=0.7)
        if detailed:
            _time_labels(ax, line, per_step if dense.get("outputs") else 1, dt, colour)
        known = outputs[np.all(np.isfinite(outputs), axis=1)]
        star = 11 if detailed else 6
        ax.plot(*known[0], "*", color="cyan", ms=star, mec="k", mew=0.4)
        ax.plot(*known[-1], "*", color="yellow", ms=star, mec="k", mew=0.4)
        for end, offset in ((known[0], (-10, 4)), (known[-1], (4, 3))):
            ax.annotate(agent_id, end, textcoords="offset points", xytext=offset, fontsize=id_size,
                        color=colour, path_effects=outline)
    for contact in record.get("contacts") or []:
        ax.plot(contact["x"], contact["y"], "x", color="red", ms=9, mew=2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    group = record.get("group") or {}
    title = f"{record.get('name', 'run')}"
    if group.get("spec"):
        title += f"   group: {group['spec']}"
    ax.set_title(_title(title), fontsize=9)
    if paths:
        handles, _ = ax.get_legend_handles_labels()
        marks = [
            Line2D([], [], color="k", lw=1.1, label="path (executed, every physics sub-step)"
                   if any(d.get("dense") for d in agents.values()) else "path"),
            Line2D([], [], color="k", marker="o", ls="", ms=3, label="planned samples"),
            Line2D([], [], color="cyan", marker="*", ls="", ms=10, mec="k", label="start (agent id beside)"),
            Line2D([], [], color="yellow", marker="*", ls="", ms=10, mec="k", label="end (agent id beside)"),
            Line2D([], [], color="grey", ls="--", lw=0.8, label=f"rho = {rho:g} m margin"),
            Line2D([], [], color="grey", ls=":", lw=0.8, label="region before it changed"),
        ]
        if detailed:
            marks.insert(2, Line2D([], [], color="k", marker="|", ls="", ms=6,
                                   label=f"time label (every {LABEL_EVERY_S:g} s)"))
        else:
            marks.insert(0, Line2D([], [], color="grey", lw=1.1, label=f"{len(paths)} agents, one colour each"))
        if record.get("contacts"):
            marks.append(Line2D([], [], color="red", marker="x", ls="", ms=8, mew=2, label="contact"))
        # below the map (no region hidden behind it), a fixed 6 font sizes under it (clear of the x axis's
        # ticks and label) whatever the map's height, so a tall arena does not push it off the page
        ax.legend(handles=(handles if detailed else []) + marks, fontsize=6.5, loc="upper center",
                  bbox_to_anchor=(0.5, 0.0), borderaxespad=6.0, ncol=4, framealpha=0.8)

    ax_t = fig.add_subplot(grid[0, 1])
    names = sorted({n for _, regs in history for n in regs}, key=_natural)
    inside_of = {agent_id: {name: _inside(history, name, outputs) for name in names}
                 for agent_id, outputs in paths.items()}
    if detailed:
        _time_rows(ax_t, inside_of, dt)
    else:
        _time_counts(fig, ax_t, inside_of, names, dt)
    ax_t.set_xlabel("time (s)")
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
        if detailed:
            for agent_id, values in latencies.items():
                steps = [k for k, v in enumerate(values) if v is not None]
                ax_l.plot([k * dt for k in steps], [values[k] * 1000 for k in steps], ".-", lw=0.8, ms=3,
                          color=colour_of.get(agent_id, "k"), label=agent_id)
        else:
            _latency_spread(ax_l, latencies, dt)
        ax_l.set_xlabel("time (s)")
        ax_l.set_ylabel("re-plan latency (ms)")
        ax_l.set_yscale("log")
        ax_l.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight", pad_inches=0.15)  # nothing drawn is cut at the edge
    plt.close(fig)
    return out
