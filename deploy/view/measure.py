"""Does the view keep up?  ``python -m deploy.view.measure SCENARIO [--lockstep]``

Starts ``mtlplan run SCENARIO --view`` (real-time clock by default), opens the
page in headless Chromium, and watches the run with its own client.  For each
step k: ``arrived[k]`` = wall time the last robot's state of step k reached
the client (the env published it then, give or take a loopback hop),
``painted[k]`` = wall time the page first painted a frame holding step k.
Prints the lag ``painted - arrived`` per step in seconds and in steps of dt
(median, 95th percentile, max, steps over one dt).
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

from deploy.client import connect
from deploy.view.browser import Browser
from spec.scenario import load_scenario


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
        arrived: dict[int, float] = {}
        seen: dict[int, set[str]] = {}
        async with connect(workdir / "run", source="measure") as run, \
                Browser(workdir / "profile") as browser:
            page = await browser.open(url)
            await page.wait_for("window.mtlView && mtlView.ready", 120)
            visible = await page.evaluate("document.visibilityState")
            async for state in run.states():
                seen.setdefault(state.step, set()).add(state.agent)
                if len(seen[state.step]) == n and state.step not in arrived:
                    arrived[state.step] = time.time()
                    if state.step == horizon:
                        break
            await page.wait_for(f"mtlView.renderedAt[{horizon}]", 60)
            painted = {int(k): v / 1000.0 for k, v in (await page.evaluate("mtlView.renderedAt")).items()}
            await page.screenshot(workdir / "view.png")
        await asyncio.wait_for(proc.wait(), 120)
        drain.cancel()
    finally:
        if proc.returncode is None:
            os.killpg(proc.pid, signal.SIGTERM)
            await proc.wait()
    steps = sorted(k for k in arrived if k in painted)
    lag = np.array([painted[k] - arrived[k] for k in steps])
    return {"agents": n, "steps": len(steps), "dt": dt, "clock": clock, "page_visibility": visible,
            "lag_s": {"median": float(np.median(lag)), "p95": float(np.percentile(lag, 95)), "max": float(lag.max())},
            "lag_steps_max": float(lag.max() / dt), "steps_over_one_dt": int((lag > dt).sum()),
            "screenshot": str(workdir / "view.png")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", type=Path)
    parser.add_argument("--lockstep", action="store_true", help="lockstep clock instead of real time")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mtlplan-view-measure-"))
    result = asyncio.run(measure(args.scenario, "lockstep" if args.lockstep else "realtime", workdir))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
