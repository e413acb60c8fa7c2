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
              "p = subprocess.Popen([sys.executable, '-m', 'deploy.cli', 'plan', 'scenarios/team6.toml', '--json'],"
              " stdout=subprocess.PIPE, stderr=subprocess.PIPE)\n"
              "p.stdout.close()  # before the plan is printed\n"
              "err = p.stderr.read().decode(); code = p.wait()\n"
              "print(code); print(err)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    code, _, err = done.stdout.partition("\n")
    assert code == "0", done.stdout
    assert "Broken pipe" not in err and "Traceback" not in err, err


def test_a_sub_command_loads_only_its_own_module():
    """``mtlplan agent`` (one per robot) must not pay for plotting, physics or benchmarks."""
    probe = ("import sys; from deploy.cli import build_parser; build_parser('agent'); "
             "print(sorted(m for m in ('matplotlib', 'pymunk', 'deploy.launcher', 'deploy.plot') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
    whole = subprocess.run([sys.executable, "-m", "deploy.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert whole.returncode == 0 and all(name in whole.stdout for name in ("run", "agent", "plan", "bench"))
