"""User-facing text: messages that name the real problem, and command-line etiquette."""
from __future__ import annotations

import subprocess
import sys

import pytest

from spec.errors import GeometryError
from spec.geometry import Polytope


def test_a_bow_tie_vertex_order_is_called_a_crossing_boundary_not_collinear():
    with pytest.raises(GeometryError, match="crosses itself"):
        Polytope.polygon([[0, 0], [1, 1], [1, 0], [0, 1]])
    with pytest.raises(GeometryError, match="collinear or coincide"):
        Polytope.polygon([[0, 0], [1, 1], [2, 2]])


def test_a_closed_pipe_ends_quietly_with_exit_0():
    """``mtlplan plan ... --json | true``: no 'Broken pipe' error, exit status 0."""
    script = ("import subprocess, sys\n"
              "p = subprocess.Popen([sys.executable, '-m', 'deploy.cli', 'plan', 'scenarios/default.toml', '--json'],"
              " stdout=subprocess.PIPE, stderr=subprocess.PIPE)\n"
              "p.stdout.close()  # before the plan is printed\n"
              "err = p.stderr.read().decode(); code = p.wait()\n"
              "print(code); print(err)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=False)
    code, _, err = done.stdout.partition("\n")
    assert code == "0", done.stdout
    assert "Broken pipe" not in err and "Traceback" not in err, err


def test_a_sub_command_loads_only_its_own_module():
    """``mtlplan agent`` (one per robot) must not pay for plotting, physics or benchmarks."""
    probe = ("import sys; from deploy.cli import build_parser; build_parser('agent'); "
             "print(sorted(m for m in ('matplotlib', 'pymunk', 'deploy.launcher', 'deploy.plot') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
    whole = subprocess.run([sys.executable, "-m", "deploy.cli", "--help"], capture_output=True, text=True, timeout=120,
                           check=False)
    assert whole.returncode == 0 and all(name in whole.stdout for name in ("run", "agent", "plan", "bench"))


@pytest.mark.parametrize("command", [["hub"], ["plan"], ["plot"], ["bench"], ["bench", "single"], ["bench", "faults"]])
def test_help_reads_as_plain_text(command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """No reStructuredText markup and no dissertation jargon in ``--help``."""
    from deploy.cli import main

    try:
        code = main([*command, "--help"])
    except SystemExit as done:  # argparse's own exit
        code = done.code
    assert code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: mtlplan")
    for markup in ("``", ":class:", ":func:", ":data:", "Algorithm ", "DESIGN.md", "issue's"):
        assert markup not in text, (markup, text)


def test_plan_on_a_group_scenario_prints_a_line_per_agent(capsys: pytest.CaptureFixture[str]) -> None:
    from deploy.cli import main
    from spec.scenario import default_scenario_path

    assert main(["plan", str(default_scenario_path().parent / "reach3.toml")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("scenario reach3: group satisfied, group robustness ") and " m, " in lines[0]
    agents = [line for line in lines if line.startswith("agent ")]
    assert [line.split(":")[0] for line in agents] == ["agent 1", "agent 2", "agent 3"]
    assert all("feasible  own spec robustness " in line and " m  cost " in line for line in agents)
    assert sum("serves wp" in line for line in agents) == 2  # reach3: two waypoints, each served by one agent
