"""Does the view keep up?  ``python -m deploy.view.measure SCENARIO [--lockstep | --synthetic]``

Starts ``mtlplan run SCENARIO --view`` (real-time clock by default), opens the
page in headless Chromium, and watches the run with its own client.  For each
step k: ``arrived[k]`` = wall time the last robot's state of step k reached
the client (the env published it then, give or take a loopback hop),
``painted[k]`` = wall time the page first painted a frame holding every
robot's state of step k.  Prints the lag ``painted - arrived`` per step in
seconds and in steps of dt (median, 95th percentile, max, steps over one dt).

``--synthetic`` measures the view alone, without planners: a stand-in env
process publishes, every dt of wall time, what a real run publishes per step
(a state, a control and a fresh plan per robot, the hub status) for the
scenario's robots, and ``mtlplan view --run NAME --connect ENDPOINT`` attaches
to it as to a real run.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deploy.client import Run, connect
from deploy.launcher import free_port
from deploy.view.browser import Browser, Page
from spec.keys import Keys
from spec.messages import PlanReport
from spec.scenario import Scenario, load_scenario
from spec.transport import ZenohTransport, build_config
from spec.wire import AgentState, Control, HubStatus, RegionsUpdate, encode


async def _line(proc: asyncio.subprocess.Process, pattern: str, timeout: float) -> re.Match[str]:
    assert proc.stdout is not None

    async def scan() -> re.Match[str]:
        assert proc.stdout is not None
        while line := (await proc.stdout.readline()).decode(errors="replace"):
            if (m := re.search(pattern, line)) is not None:
                return m
        raise RuntimeError(f"the run ended before printing /{pattern}/")

    return await asyncio.wait_for(scan(), timeout)


async def measure(scenario_path: Path, clock: str, workdir: Path) -> dict[str, object]:
    scenario = load_scenario(scenario_path)
    n, horizon, dt = len(scenario.agents), scenario.horizon, scenario.dt
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "deploy.cli", "run", str(scenario_path), f"--{clock}", "--view",
        "--out", str(workdir / "run"), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        stdin=asyncio.subprocess.DEVNULL, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        await _line(proc, r"^run (\S+): .* zenoh router on (\S+)", 300)  # connection.json is written
        url = (await _line(proc, r"^view: open (\S+)", 300)).group(1)
        drain = asyncio.create_task(proc.stdout.read())  # type: ignore[union-attr]
        async with connect(workdir / "run", source="measure") as run, \
                Browser(workdir / "profile") as browser:
            page = await browser.open(url)
            await page.wait_for("window.mtlView && mtlView.ready", 120)
            visible = await page.evaluate("document.visibilityState")
            watching = asyncio.ensure_future(_watch(run, page, n, horizon))
            ended = asyncio.ensure_future(proc.wait())
            await asyncio.wait({watching, ended}, return_when=asyncio.FIRST_COMPLETED)
            if not watching.done():
                watching.cancel()
                failure = json.loads((workdir / "run" / "record.json").read_text())["runtime"].get("failure")
                raise RuntimeError(f"the run ended before its last step: {failure}")
            arrived, painted = watching.result()
            await page.screenshot(workdir / "view.png")
        await asyncio.wait_for(ended, 120)
        drain.cancel()
    finally:
        if proc.returncode is None:
            os.killpg(proc.pid, signal.SIGTERM)
            await proc.wait()
    return _summary(arrived, painted, n, dt, clock, visible, workdir)


def _summary(arrived: dict[int, float], page: dict[int, tuple[float, float]], n: int, dt: float, clock: str,
             visible: str, workdir: Path) -> dict[str, object]:
    """Lag per step: ``painted - arrived`` (split into reaching the page and painting it)."""
    steps = sorted(k for k in arrived if k in page)
    lag = np.array([page[k][1] - arrived[k] for k in steps])
    to_page = np.array([page[k][0] - arrived[k] for k in steps])

    def stats(x: np.ndarray) -> dict[str, float]:
        return {"median": round(float(np.median(x)), 3), "p95": round(float(np.percentile(x, 95)), 3),
                "max": round(float(x.max()), 3)}

    return {"agents": n, "steps": len(steps), "dt": dt, "clock": clock, "page_visibility": visible,
            "lag_s": stats(lag), "of_which_reaching_the_page_s": stats(to_page),
            "lag_steps_max": round(float(lag.max() / dt), 2), "steps_over_one_dt": int((lag > dt).sum()),
            "screenshot": str(workdir / "view.png")}


async def _watch(run: Run, page: Page, n: int, horizon: int
                 ) -> tuple[dict[int, float], dict[int, tuple[float, float]]]:
    """Arrival time of each complete step at the client, and when the page had it (received, painted)."""
    arrived: dict[int, float] = {}
    seen: dict[int, set[str]] = {}
    async for state in run.states():
        seen.setdefault(state.step, set()).add(state.agent)
        if len(seen[state.step]) == n and state.step not in arrived:
            arrived[state.step] = time.time()
            if state.step == horizon:
                break
    await page.wait_for(f"mtlView.renderedAt[{horizon}]", 60)
    painted = {int(k): v / 1000.0 for k, v in (await page.evaluate("mtlView.renderedAt")).items()}
    received = {int(k): v / 1000.0 for k, v in (await page.evaluate("mtlView.receivedAt")).items()}
    return arrived, {k: (received.get(k, v), v) for k, v in painted.items()}


async def measure_synthetic(scenario_path: Path, workdir: Path) -> dict[str, object]:
    """The view of a stand-in env that publishes a real run's per-step traffic for the scenario's robots."""
    scenario = load_scenario(scenario_path)
    n, horizon, dt = len(scenario.agents), scenario.horizon, scenario.dt
    endpoint, run_name = f"tcp/127.0.0.1:{free_port()}", "measure-synthetic"
    router = ZenohTransport(build_config(listen=[endpoint], mode="router", multicast_scouting=False))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    view = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "deploy.cli", "view", "--run", run_name, "--connect", endpoint,
        "--scenario", str(scenario_path), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        stdin=asyncio.subprocess.DEVNULL, start_new_session=True, env=env)
    fake: asyncio.subprocess.Process | None = None
    try:
        url = (await _line(view, r"^view: open (\S+)", 120)).group(1)
        async with connect(run_name, endpoint=endpoint, source="measure") as run, \
                Browser(workdir / "profile") as browser:
            page = await browser.open(url)
            await page.wait_for("window.mtlView && mtlView.ready", 120)
            visible = await page.evaluate("document.visibilityState")
            fake = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "deploy.view.measure", str(scenario_path), "--fake-env", run_name, endpoint,
                stdin=asyncio.subprocess.DEVNULL, start_new_session=True, env=env)
            arrived, painted = await _watch(run, page, n, horizon)
            await page.screenshot(workdir / "view.png")
        await asyncio.wait_for(fake.wait(), 60)
    finally:
        for proc in (fake, view):
            if proc is not None and proc.returncode is None:
                os.killpg(proc.pid, signal.SIGTERM)
                await proc.wait()
        await asyncio.get_running_loop().run_in_executor(None, router.close)
    return _summary(arrived, painted, n, dt, "synthetic realtime", visible, workdir)


def fake_env(scenario: Scenario, run: str, endpoint: str) -> None:
    """Publish, every dt of wall time, each robot's state, control and a fresh plan, and the hub status."""
    keys, dt, horizon = Keys(run), scenario.dt, scenario.horizon
    with ZenohTransport(build_config(connect=[endpoint], mode="client", multicast_scouting=False)) as t:
        first = scenario.agents[0].id
        if not t.wait_matching(keys.state(first), 60):
            raise SystemExit("fake env: nobody subscribed")
        time.sleep(1.0)  # every subscriber (view, client) has declared by now
        t.publish(keys.regions, encode(RegionsUpdate(0, 0.0, 0, scenario.regions, "initial")))
        times = np.arange(horizon + 1) * dt
        t0 = time.monotonic()
        for k in range(horizon + 1):
            time.sleep(max(0.0, t0 + k * dt - time.monotonic()))
            for i, agent in enumerate(scenario.agents):
                x0, y0 = float(agent.start[0]), float(agent.start[1])
                path = np.column_stack([x0 + 0.4 * times, y0 + 0.3 * np.sin(times + i)])
                heading = float(np.arctan2(path[min(k + 1, horizon), 1] - path[k, 1], 0.2))
                pose = (float(path[k, 0]), float(path[k, 1]), heading)
                t.publish(keys.state(agent.id), encode(AgentState(agent.id, k, k * dt, pose, 0.4)))
                if k < horizon:
                    t.publish(keys.control(agent.id), encode(Control(
                        agent.id, k, k, (0.0, 0.0), ((0.4, 0.4),), 0.0, 0.05, 0.06, False, "feasible", 0.1)))
                    states = np.column_stack([path, np.full(len(path), 0.4), np.zeros(len(path))])
                    t.publish(keys.plan(agent.id), encode(PlanReport(
                        run, agent.id, k + 1, k, "feasible", path, states, np.zeros((horizon, 2)), 0.1, 1.0, ())))
            t.publish(keys.hub_status, encode(HubStatus(k, 0.1, {}, 1, True, "satisfied")))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", type=Path)
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="lockstep clock instead of real time")
    clock.add_argument("--synthetic", action="store_true", help="the view alone, fed by a stand-in env")
    clock.add_argument("--fake-env", nargs=2, metavar=("RUN", "ENDPOINT"), help=argparse.SUPPRESS)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    if args.fake_env:
        fake_env(load_scenario(args.scenario), *args.fake_env)
        return 0
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mtlplan-view-measure-"))
    workdir.mkdir(parents=True, exist_ok=True)
    if args.synthetic:
        result = asyncio.run(measure_synthetic(args.scenario, workdir))
    else:
        result = asyncio.run(measure(args.scenario, "lockstep" if args.lockstep else "realtime", workdir))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
