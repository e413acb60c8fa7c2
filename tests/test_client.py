"""The asyncio client API (deploy.client) against a real run in a subprocess."""
from __future__ import annotations

import asyncio
import json
import re
import signal
import sys

import aiohttp
import numpy as np
import pytest
from view_live import start_run

from deploy.client import InjectAnswer, RunEvent, connect
from spec.errors import MtlplanError

WAIT_S = 60.0  # generous: a loaded machine starts a run slowly


async def _first(stream, predicate, timeout: float = WAIT_S):  # type: ignore[no-untyped-def]
    async def scan():  # type: ignore[no-untyped-def]
        async for item in stream:
            if predicate(item):
                return item
        raise AssertionError("the stream ended before the awaited item")

    return await asyncio.wait_for(scan(), timeout)


@pytest.mark.slow
@pytest.mark.asyncio
async def test_watch_and_move_a_region_of_a_live_run(tmp_path):
    live = start_run(tmp_path)
    try:
        await asyncio.to_thread(live.endpoint)  # the run folder's connection.json is written by then
        async with connect(live.out, source="pytest") as run:
            states, events = run.states(), run.events()
            first = await _first(states, lambda s: s.step >= 1)
            assert first.agent in ("1", "2")
            regions = await _first(run.regions(), lambda u: "wp1" in u.regions)
            centre = regions.regions["wp1"].center
            assert np.allclose(centre, (-4.0, 3.5))

            answer = await run.inject.move("wp1", to=(3.0, 3.5))
            assert isinstance(answer, InjectAnswer) and answer.applied, answer
            assert answer.revision > regions.revision
            assert np.allclose(run.current_regions()["wp1"].center, (3.0, 3.5))
            changed = await _first(events, lambda e: e.kind == "regions_changed")
            assert "pytest move wp1" in changed.detail["cause"]
            sent = await _first(events, lambda e: e.kind == "inject")
            assert sent == RunEvent(sent.step, "inject", {**sent.detail, "applied": True})

            # refusals come back as answers, nothing is sent and nothing breaks
            bent = await run.inject.add("bent", polygon=[(0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2)])
            assert not bent.applied and "convex" in bent.reason
            ghost = await run.inject.remove("no_such_region")  # the env's own answer
            assert not ghost.applied and "no region 'no_such_region'" in ghost.reason, ghost
            taken = await run.inject.add("wp2", box=(0, 1, 0, 1))
            assert not taken.applied and "exists already" in taken.reason, taken
            away = await run.inject.add("far", box=(50, 51, 50, 51))
            assert not away.applied and "outside the workspace" in away.reason, away

            plan = await _first(run.plans(), lambda p: p.from_step > first.step)
            assert plan.outputs.shape[1] == 2
            later = await _first(states, lambda s: s.step >= answer_step(run) + 1)
            assert later.revision >= answer.revision  # the env's states carry the new regions revision
            await _attach_view(live.out)
        assert run._transport is not None and run._transport.session.is_closed()
        async for _ in states:  # a stream ends when its run is closed
            pytest.fail("a closed run's stream still yields")
    finally:
        code = await asyncio.to_thread(live.stop)
    assert code == 143, "\n".join(live.lines[-20:])
    record = json.loads((live.out / "record.json").read_text())
    assert record["runtime"]["interrupted"] == "SIGTERM"
    moved = [h for h in record["regions_history"] if h["step"] > 0]
    assert moved, "the record has no regions change"
    assert any(e["kind"] == "regions_changed" and "pytest move wp1" in e["cause"] for e in record["events"])


async def _attach_view(run_dir) -> None:  # type: ignore[no-untyped-def]
    """``mtlplan view --run-dir`` joins the running run: its page's websocket streams the live run; SIGTERM ends it."""
    view = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "deploy.cli", "view", "--run-dir", str(run_dir), stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT, stdin=asyncio.subprocess.DEVNULL)
    try:
        url = None
        while url is None:
            line = (await asyncio.wait_for(view.stdout.readline(), WAIT_S)).decode()  # type: ignore[union-attr]
            assert line, "mtlplan view ended before it printed its URL"
            url = m.group(1) if (m := re.search(r"^view: open (\S+)", line)) else None
        async with aiohttp.ClientSession() as http, http.ws_connect(url + "ws") as ws:
            snapshot = await asyncio.wait_for(ws.receive_json(), WAIT_S)
            assert snapshot["meta"]["mode"] == "live" and snapshot["meta"]["agents"] == ["1", "2"]
            while not (delta := await asyncio.wait_for(ws.receive_json(), WAIT_S)).get("frames"):
                pass
            assert {frame[1] for frame in delta["frames"]} <= {"1", "2"}
    finally:
        view.send_signal(signal.SIGTERM)
        code = await asyncio.wait_for(view.wait(), 30)  # closed its session: no hang
    assert code == 143


def answer_step(run) -> int:  # type: ignore[no-untyped-def]
    return run.regions_update.step


@pytest.mark.asyncio
async def test_connect_names_what_is_missing(tmp_path):
    with pytest.raises(MtlplanError, match=re.escape("connection.json does not exist")):
        async with connect(tmp_path):
            pass
    with pytest.raises(MtlplanError, match="does not exist"):
        await connect(tmp_path / "nowhere")
    with pytest.raises(MtlplanError, match="run name"):
        await connect(None, endpoint="tcp/127.0.0.1:1")


@pytest.mark.asyncio
async def test_a_stream_buffers_filters_and_ends(monkeypatch):
    import deploy.client as client

    monkeypatch.setattr(client, "STREAM_BUFFER", 3)
    gone = []
    stream = client.Stream(gone.append, accept=lambda n: n % 2 == 0)
    for n in range(10):
        stream._push(n)
    assert stream.dropped == 2  # 0..8 even = 5 items, the buffer keeps the newest 3
    assert [await stream.__anext__() for _ in range(3)] == [4, 6, 8]
    waiting = asyncio.ensure_future(stream.__anext__())
    await asyncio.sleep(0)
    assert not waiting.done()  # nothing buffered: the reader waits without blocking the loop
    stream._push(10)
    assert await asyncio.wait_for(waiting, 5) == 10
    await stream.aclose()
    assert gone == [stream]
    with pytest.raises(StopAsyncIteration):
        await stream.__anext__()
