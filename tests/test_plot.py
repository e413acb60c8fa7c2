"""paths.png stays legible at any team size: drawn from synthetic records (no run needed)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

import deploy.plot
from deploy.generate import generate_scenario
from deploy.plot import agent_colours, plot_record
from spec.scenario import parse_scenario


def synthetic_record(n_agents: int) -> dict:
    """A record of a generated ``n_agents`` scenario in which every robot drives straight to the goal."""
    scenario = parse_scenario(generate_scenario(n_agents), f"generated-{n_agents}")
    goal = scenario.regions["goal"].center
    rng = np.random.default_rng(n_agents)
    steps = scenario.horizon + 1
    agents, latencies = {}, {}
    for agent in scenario.agents:
        start = scenario.dynamics.C @ agent.start
        end = goal + rng.uniform(-1.0, 1.0, 2)
        outputs = start + np.linspace(0.0, 1.0, steps)[:, None] * (end - start)
        agents[agent.id] = {"outputs": outputs.tolist(), "planned_outputs": outputs.tolist()}
        latencies[agent.id] = rng.lognormal(-3.0, 0.6, scenario.horizon).tolist()
    regions = {name: poly.to_dict() for name, poly in scenario.regions.items()}
    return {"name": scenario.name, "dt": scenario.dt, "rho": scenario.rho,
            "workspace": scenario.workspace.to_dict(), "regions": regions, "agents": agents,
            "group": {"spec": scenario.group_spec}, "regions_history": [{"step": 0, "regions": regions}],
            "latencies": latencies, "events": [{"step": 10, "kind": "regions_changed"}], "contacts": []}


@pytest.mark.parametrize("n_agents", [3, 12, 100])
def test_the_legend_and_title_stay_clear_of_the_arena(n_agents, tmp_path, monkeypatch):
    figures = []
    monkeypatch.setattr(deploy.plot.plt, "close", figures.append)  # keep the figure to measure it
    out = plot_record(synthetic_record(n_agents), tmp_path / "paths.png")
    assert out.stat().st_size > 10_000
    (fig,) = figures
    renderer = fig.canvas.get_renderer()
    arena = fig.axes[0]
    legend = arena.get_legend()
    assert legend is not None
    arena_box = arena.get_window_extent(renderer)
    legend_box = legend.get_window_extent(renderer)
    assert not arena_box.overlaps(legend_box), (arena_box, legend_box)
    assert legend_box.y1 <= arena_box.y0  # below the map
    figure_box = fig.bbox
    assert figure_box.y0 <= legend_box.y0 and figure_box.x0 <= legend_box.x0 and legend_box.x1 <= figure_box.x1, \
        (figure_box, legend_box)  # on the page, not cut at its edge
    x_label = arena.xaxis.label.get_window_extent(renderer)
    assert legend_box.y1 <= x_label.y0, (legend_box, x_label)  # under the axis label, not over it
    for ax in fig.axes:  # no title cut off at the figure's edge
        title = ax.title.get_window_extent(renderer)
        assert figure_box.x0 <= title.x0 and title.x1 <= figure_box.x1 and title.y1 <= figure_box.y1, ax.get_title()
    n_entries = len(legend.get_texts())
    assert n_entries < 30  # at 100 agents: the marks, not 100 names
    plt.close(fig)


@pytest.mark.parametrize("n", [3, 10, 12, 20, 100])
def test_every_agent_gets_its_own_colour(n):
    colours = {tuple(round(c, 3) for c in colour) for colour in agent_colours(n)}
    assert len(colours) == n
