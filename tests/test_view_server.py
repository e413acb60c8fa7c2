"""The view server without a browser: the token, the websocket protocol, the record reader, the CLI."""
from __future__ import annotations

import asyncio
import json
from types import SimpleNamespace

import aiohttp
import pytest
from test_view_browser import _record

from deploy.cli import main
from deploy.view.model import frame_of, replay_snapshot
from deploy.view.server import ReplayFeed, ViewServer
from spec.errors import MtlplanError


@pytest.mark.asyncio
async def test_token_guards_every_url_and_the_websocket_speaks_json():
    server = ViewServer(ReplayFeed(replay_snapshot(_record())))
    url = await server.start()
    base = f"http://127.0.0.1:{server.port}"
    try:
        async with aiohttp.ClientSession() as http:
            for path in ("/", "/index.html", "/app.js", "/ws", f"/{server.token[:-1]}/", f"/x{server.token}/ws"):
                async with http.get(base + path, allow_redirects=False) as reply:
                    assert reply.status == 403, path
                    assert "token" in await reply.text()
            for name, kind in (("", "text/html"), ("app.js", "text/javascript"), ("style.css", "text/css")):
                async with http.get(url + name) as reply:
                    assert reply.status == 200 and reply.content_type == kind
            async with http.get(url.rstrip("/"), allow_redirects=False) as reply:
                assert reply.status == 302 and reply.headers["Location"] == f"/{server.token}/"
            async with http.ws_connect(url + "ws") as ws:
                snapshot = await asyncio.wait_for(ws.receive_json(), 10)
                assert snapshot["type"] == "snapshot" and snapshot["meta"]["mode"] == "replay"
                assert sorted(snapshot["meta"]["agents"]) == ["a", "b"]
                await ws.send_str("{not json")
                bad = await asyncio.wait_for(ws.receive_json(), 10)
                assert bad["type"] == "answer" and not bad["applied"] and "malformed" in bad["reason"]
                await ws.send_json({"op": "inject", "id": 7, "kind": "move", "region": "rock", "to": [0, 0]})
                refused = await asyncio.wait_for(ws.receive_json(), 10)
                assert refused["id"] == 7 and not refused["applied"] and "replay" in refused["reason"]
    finally:
        await server.stop()


def test_a_frame_carries_the_sub_step_path_when_the_state_has_one():
    plain = SimpleNamespace(step=3, agent="a", pose=(1.0, 2.0, 0.5))
    assert frame_of(plain) == [3, "a", 1.0, 2.0, 0.5]
    moving = SimpleNamespace(step=3, agent="a", pose=(1.0, 2.0, 0.5), path=((0.5, 1.5), (1.0, 2.0)))
    assert frame_of(moving) == [3, "a", 1.0, 2.0, 0.5, [[0.5, 1.5], [1.0, 2.0]]]


def test_replay_snapshot_reads_a_record_and_names_what_is_not_one():
    snap = replay_snapshot(_record())
    assert snap["meta"]["horizon"] == 4 and snap["meta"]["workspace"] == [-5, 5, -3, 3]
    assert len(snap["frames"]) == 10 and snap["dense"]["a"]["per_step"] == 2 and "b" not in snap["dense"]
    assert [r["step"] for r in snap["regions"]] == [0, 2] and snap["regions"][1]["cause"] == "inject move rock"
    assert any(e["kind"] == "contact" for e in snap["events"])
    json.dumps(snap)  # the page's snapshot is plain JSON
    gappy = _record()
    gappy["agents"]["a"]["dense"]["outputs"][3] = None  # a step without a path: the samples alone
    assert "a" not in replay_snapshot(gappy)["dense"]
    with pytest.raises(MtlplanError, match="not an mtlplan run record"):
        replay_snapshot({"dt": 0.5}, "x.json")


def test_view_command_errors_are_one_sentence(tmp_path, capsys, monkeypatch):
    assert main(["view", str(tmp_path / "missing.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "junk.json").write_text("[1, 2]")
    assert main(["view", str(tmp_path / "junk.json")]) == 2
    assert "not an mtlplan run record" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)
    assert main(["view"]) == 2
    assert "no run started from this folder" in capsys.readouterr().err
    assert main(["view", "--run-dir", str(tmp_path)]) == 2
    assert "scenario" in capsys.readouterr().err
    assert main(["view", "--port", "70000", "x.json"]) == 2
    assert "not a port number" in capsys.readouterr().err
    assert main(["run", "--view", "-1"]) == 2


@pytest.mark.asyncio
async def test_odd_requests_get_an_answer_each():
    class Broken(ReplayFeed):
        async def act(self, request):  # type: ignore[no-untyped-def]
            raise RuntimeError("boom")

    server = ViewServer(Broken(replay_snapshot(_record())))
    url = await server.start()
    try:
        async with aiohttp.ClientSession() as http, http.ws_connect(url + "ws") as ws:
            await asyncio.wait_for(ws.receive_json(), 10)  # the snapshot
            await ws.send_json({"op": "inject", "id": 1, "kind": "add", "region": "x", "box": [0, 1, 0, 1]})
            await ws.send_json(["not", "a", "request"])
            answers = [await asyncio.wait_for(ws.receive_json(), 10) for _ in range(2)]
            assert {a["id"] for a in answers} == {1, None} and not any(a["applied"] for a in answers)
            assert any("boom" in a["reason"] for a in answers) and any("malformed" in a["reason"] for a in answers)
    finally:
        await server.stop()


@pytest.mark.asyncio
async def test_live_feed_refuses_malformed_edits_without_sending():
    from deploy.view.server import LiveFeed

    class Offline:  # the parts of a Run the feed's act() reads; an inject here would fail the test
        revision = 3

        class inject:
            @staticmethod
            async def move(*_a, **_k):  # type: ignore[no-untyped-def]
                raise AssertionError("a malformed edit reached the inject path")

            add = remove = move

    feed = LiveFeed(Offline(), {"agents": []})  # type: ignore[arg-type]
    for request in ({"kind": "grow", "region": "a"}, {"kind": "move", "region": 5},
                    {"kind": "move", "region": "a", "to": ["x", 1]}, {"kind": "add", "region": "a", "box": {"x": 1}},
                    {"kind": "move", "region": "a", "to": [float("nan"), 1]}):
        answer = await feed.act(request)
        assert not answer.applied and "malformed" in answer.reason, (request, answer)
