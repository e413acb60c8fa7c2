"""The browser view end to end in a real headless Chromium (Debian's package; skipped without one)."""
from __future__ import annotations

import asyncio
import json
import math

import pytest
from view_live import start_run

from deploy.view.browser import Browser, find_browser
from deploy.view.model import replay_snapshot
from deploy.view.server import ReplayFeed, ViewServer

pytestmark = pytest.mark.skipif(find_browser() is None,
                                reason="no chromium on PATH (apt-get install chromium; .ci/run installs it)")

WAIT_S = 60.0


def _base(url: str) -> str:
    return url.split("/", 3)[0] + "//" + url.split("/", 3)[2]


@pytest.mark.slow
@pytest.mark.asyncio
async def test_live_page_shows_robots_and_a_drag_moves_a_region(tmp_path):
    live = start_run(tmp_path, "--view")
    try:
        url = (await asyncio.to_thread(live.wait_line, r"^view: open (\S+)")).group(1)
        async with Browser(tmp_path / "profile") as browser:
            assert await browser.status_of(_base(url) + "/") == 403
            assert await browser.status_of(_base(url) + "/not-the-token/") == 403
            assert await browser.status_of(_base(url) + "/not-the-token/ws") == 403
            page = await browser.open(url)
            await page.wait_for("window.mtlView && mtlView.ready && mtlView.M.maxStep >= 1 "
                                "&& mtlView.robotsDrawn().length === 2", WAIT_S)
            assert sorted(await page.evaluate("mtlView.robotsDrawn()")) == ["1", "2"]
            await page.screenshot(tmp_path / "live.png")

            start = await page.evaluate("mtlView.screenOf(...mtlView.regionCentre('wp1'))")
            end = await page.evaluate("mtlView.screenOf(3, 3.5)")
            await page.drag(tuple(start), tuple(end))
            answer = await page.wait_for("mtlView.answers.find(a => a.region === 'wp1')", WAIT_S)
            assert answer["applied"], answer
            centre = await page.wait_for(
                "(c => c && Math.hypot(c[0] - 3, c[1] - 3.5) < 0.15 && c)(mtlView.regionCentre('wp1'))", WAIT_S)
            assert math.hypot(centre[0] - 3, centre[1] - 3.5) < 0.15

            # bad input from the page is refused with a reason, and the page goes on
            await page.evaluate("mtlView.setTool('polygon'); document.getElementById('new-name').value = 'bent'")
            for x, y in ((0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2), (0, 0)):
                await page.click(*await page.evaluate(f"mtlView.screenOf({x}, {y})"))
            bent = await page.wait_for("mtlView.answers.find(a => a.region === 'bent')", WAIT_S)
            assert not bent["applied"] and "convex" in bent["reason"]
            await page.evaluate("mtlView.setTool('box'); document.getElementById('new-name').value = 'wp2'")
            await page.drag(tuple(await page.evaluate("mtlView.screenOf(-1, -1)")),
                            tuple(await page.evaluate("mtlView.screenOf(0, 0)")))
            taken = await page.wait_for("mtlView.answers.find(a => a.region === 'wp2')", WAIT_S)
            assert not taken["applied"] and "exists already" in taken["reason"]  # the env's reason
            shown = await page.evaluate("document.getElementById('answer').textContent")
            assert "refused" in shown and "exists already" in shown
            await page.evaluate("mtlView.setTool('move')")  # wp2 dragged far below the arena
            await page.drag(tuple(await page.evaluate("mtlView.screenOf(...mtlView.regionCentre('wp2'))")),
                            tuple(await page.evaluate("mtlView.screenOf(4, -9.8)")))
            away = await page.wait_for("mtlView.answers.find(a => a.region === 'wp2' && a.kind === 'move')", WAIT_S)
            assert not away["applied"] and "outside the workspace" in away["reason"], away
            back = await page.wait_for("(c => c && Math.abs(c[1] + 3.5) < 0.01 && c)(mtlView.regionCentre('wp2'))",
                                       WAIT_S)
            assert back[0] == pytest.approx(4.0, abs=0.01)  # a refused drag snaps back
            await page.screenshot(tmp_path / "refused.png")
            assert not [c for c in page.console if c.startswith("exception")], page.console
    finally:
        code = await asyncio.to_thread(live.stop)
    assert code == 143, "\n".join(live.lines[-20:])
    record = json.loads((live.out / "record.json").read_text())
    moved = [e for e in record["events"] if e["kind"] == "regions_changed" and "view move wp1" in e["cause"]]
    assert moved, record["events"]
    assert any(e["kind"] == "inject" and (e["source"], e["action"], e["region"]) == ("view", "move", "wp1")
               for e in record["events"]), record["events"]
    after = [h for h in record["regions_history"] if h["step"] >= moved[0]["step"]]
    assert after and "wp1" in after[0]["regions"]


def _record() -> dict:
    """A small finished-run record: two robots crossing, a region that moves at step 2, dense motion and contacts."""
    box = lambda x0, x1, y0, y1: {"A": [[1, 0], [0, 1], [-1, 0], [0, -1]], "b": [x1, y1, -x0, -y0]}  # noqa: E731
    outputs = {"a": [[-4 + 2 * k, 0] for k in range(5)], "b": [[4 - 2 * k, 1] for k in range(5)]}
    agents = {a: {"spec": "G !rock", "outputs": o, "states": [p + [0, 0] for p in o], "status": "feasible",
                  "robustness": 0.1, "satisfied": True, "planned_outputs": o,
                  "dense": {"per_step": 2, "outputs": [[o[0][0] + (i / 2) * (o[1][0] - o[0][0]), o[0][1]]
                                                      for i in range(3)] + list(o[1:])}}
              for a, o in outputs.items()}
    agents["a"]["dense"] = {"per_step": 2, "outputs": [[-4 + k, 0] for k in range(9)]}
    del agents["b"]["dense"]  # one with, one without: both are shown
    return {"name": "cross", "dt": 0.5, "workspace": box(-5, 5, -3, 3), "regions": {"rock": box(-1, 0, 2, 2.5)},
            "agents": agents, "regions_history": [{"step": 0, "regions": {"rock": box(-1, 0, 2, 2.5)}},
                                                  {"step": 2, "regions": {"rock": box(1, 2, -2.5, -2)}}],
            "events": [{"step": 2, "kind": "regions_changed", "cause": "inject move rock", "revision": 1}],
            "hub": [{"step": k, "robustness": 0.1, "note": "satisfied"} for k in range(5)],
            "latencies": {"a": [0.01] * 4, "b": [0.02] * 4}, "contacts": [{"step": 3, "agents": ["a", "b"]}],
            "runtime": {"run": "r1", "steps": 4}}


@pytest.mark.asyncio
async def test_replay_scrubbing_moves_the_robots(tmp_path):
    snapshot = replay_snapshot(_record())
    for frame in snapshot["frames"]:  # a live env's sub-step path into step 1: a detour through (3, 2)
        if frame[:2] == [1, "b"]:
            frame.append([[3.0, 2.0], [2.0, 1.0]])
    server = ViewServer(ReplayFeed(snapshot))
    url = await server.start()
    try:
        async with Browser(tmp_path / "profile") as browser:
            assert await browser.status_of(_base(url) + "/ws") == 403
            page = await browser.open(url)
            await page.wait_for("window.mtlView && mtlView.ready && mtlView.robotsDrawn().length === 2", WAIT_S)
            positions = []
            for t in (0, 2, 3.5):
                await page.evaluate(f"mtlView.seek({t})")
                await page.wait_for(f"document.getElementById('slider').value == '{t}'", WAIT_S)
                positions.append(await page.evaluate("[mtlView.poseOf('a'), mtlView.poseOf('b')]"))
                await page.screenshot(tmp_path / f"replay-{t}.png")
            (a0, b0), (a2, b2), (a35, _b35) = positions
            assert a0[0] == pytest.approx(-4) and b0[0] == pytest.approx(4)
            assert a2[0] == pytest.approx(0) and b2[0] == pytest.approx(0)
            assert a35[0] == pytest.approx(3)  # dense motion between samples
            drawn = await page.evaluate(
                "[...document.querySelectorAll('.robot-g circle')].map(c => +c.getAttribute('cx'))")
            assert sorted(drawn) == pytest.approx(sorted([3.0, -3.0]))  # the drawing follows the slider
            centre = await page.wait_for(  # the region as moved at step 2, once its animation is over
                "(c => c && Math.hypot(c[0] - 1.5, c[1] + 2.25) < 1e-6 && c)(mtlView.regionCentre('rock'))", WAIT_S)
            assert centre == pytest.approx([1.5, -2.25])
            await page.evaluate("mtlView.seek(0.5)")
            assert await page.evaluate("mtlView.poseOf('b').slice(0, 2)") == pytest.approx([3.0, 2.0])
            text = await page.evaluate("document.body.innerText")
            assert "contact" in text and "inject move rock" in text
            assert not [c for c in page.console if c.startswith("exception")], page.console
    finally:
        await server.stop()
