"""The ``mtlplan`` command line: ``check`` and ``generate``, exit codes and messages."""
from __future__ import annotations

import itertools
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from deploy.cli import main
from deploy.generate import generate_scenario
from spec.mtl import props
from spec.scenario import default_scenario_path, load_scenario, parse_scenario
from spec.templates import describe_group

SHIPPED = sorted(default_scenario_path().parent.glob("*.toml"))


def _broken(tmp_path: Path) -> Path:
    path = tmp_path / "broken.toml"
    path.write_text(default_scenario_path().read_text().replace("rho = 0.31", "rho = -1.0"))
    return path


def test_check_without_argument_summarises_the_default_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("scenario  default  (")
    assert "horizon 20 s = 40 steps" in out
    assert re.search(r"\n  wp1 +box x \[-5, -3\] y \[2\.5, 4\.5\]\n", out)
    assert "6 s (step 12)  move wp1 -> box x [2, 4] y [2.5, 4.5]" in out
    assert "7.5 s (step 15)  add block -> box x [4.5, 5.5] y [0.5, 2.5]" in out
    assert "template  Type II reachability" in out


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_check_every_shipped_scenario(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    scenario = load_scenario(path)
    assert f"agents    ({len(scenario.agents)})" in out
    for agent in scenario.agents:
        assert f"  start ({', '.join(f'{v:g}' for v in agent.start)})" in out
    if scenario.group_formula is not None:
        assert f"template  {describe_group(scenario.group_formula, scenario.dt)}" in out


def test_check_broken_file_exits_2_with_one_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _broken(tmp_path)
    assert main(["check", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"mtlplan: error: {path}: rho: must not be negative, got -1\n"


def test_check_missing_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(tmp_path / "absent.toml")]) == 2
    assert "absent.toml: no such file" in capsys.readouterr().err


def test_usage_errors_return_2_and_help_returns_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["generate", "--agents", "0"]) == 2
    assert "needs at least 1 agent" in capsys.readouterr().err
    assert main(["--help"]) == 0


def test_broken_file_in_a_real_process_prints_no_traceback(tmp_path: Path) -> None:
    path = _broken(tmp_path)
    done = subprocess.run([sys.executable, "-m", "deploy.cli", "check", str(path)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert "rho: must not be negative" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("n_agents", [3, 12, 100])
def test_generated_scenario_loads_back(n_agents: int, tmp_path: Path) -> None:
    path = tmp_path / f"gen{n_agents}.toml"
    assert main(["generate", "--agents", str(n_agents), "-o", str(path)]) == 0
    scenario = load_scenario(path)
    ids = [str(i) for i in range(1, n_agents + 1)]
    assert list(scenario.agent_ids) == ids
    assert describe_group(scenario.group_formula).startswith("Type I")
    assert sorted({p.agent for p in props(scenario.group_formula)}, key=int) == ids
    waypoints = [name for name in scenario.regions if name.startswith("wp")]
    assert len(waypoints) == -(-n_agents // 3)
    # the goal strip holds every robot: it spans all start heights
    starts = np.array([a.start[1] for a in scenario.agents])
    goal = scenario.regions["goal"].vertices()
    assert goal[:, 1].min() <= starts.min() and goal[:, 1].max() >= starts.max()


def test_generated_obstacles_leave_wide_gaps() -> None:
    scenario = parse_scenario(generate_scenario(60, seed=3), "<generated>")
    spans = sorted((v[:, 1].min(), v[:, 1].max())
                   for name, p in scenario.regions.items() if name.startswith("obs")
                   for v in [p.vertices()])
    gaps = [lower_next - upper for (_, upper), (lower_next, _) in itertools.pairwise(spans)]
    assert len(spans) >= 10 and min(gaps) >= 2.5 - 1e-9


def test_generate_is_reproducible_per_seed(capsys: pytest.CaptureFixture[str]) -> None:
    assert generate_scenario(12, seed=1) == generate_scenario(12, seed=1)
    assert generate_scenario(12, seed=1) != generate_scenario(12, seed=2)
    assert main(["generate", "--agents", "4", "--seed", "1"]) == 0
    assert capsys.readouterr().out == generate_scenario(4, seed=1)

