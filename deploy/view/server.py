"""The view's web server (aiohttp, 127.0.0.1 only): the page, its assets and one websocket.

Every URL lives under ``/<token>/`` (the token is printed with the URL); any
other path, or a wrong token, is answered ``403``.  On connecting, the page
gets a ``snapshot`` (see :mod:`deploy.view.model`), then ``delta`` messages at
most every :data:`FLUSH_S`; it sends ``{"op": "inject", "id", "kind",
"region", "to" | "by" | "box" | "polygon"}`` and gets ``{"type": "answer", "id",
"applied", "reason", "revision"}`` back.

A :class:`LiveFeed` turns a :class:`deploy.client.Run`'s streams into those
messages; a :class:`ReplayFeed` serves a finished run's record.
"""
from __future__ import annotations

import asyncio
import hmac
import json
import logging
import math
import secrets
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from deploy.client import InjectAnswer, Run
from deploy.view import model

log = logging.getLogger("mtlplan.view")

STATIC = Path(__file__).parent / "static"
#: seconds between two deltas to the pages (states of one step arrive spread over a few ms)
FLUSH_S = 0.05
#: a page that does not read its websocket for this long is dropped (it must not slow the others)
SEND_TIMEOUT_S = 10.0
MAX_REQUEST_BYTES = 64 * 1024


class Feed(Protocol):
    """Where the page's data comes from."""

    def snapshot(self) -> dict[str, Any]: ...
    async def act(self, request: Mapping[str, Any]) -> InjectAnswer: ...


Broadcast = Callable[[dict[str, Any]], None]


# ---------------------------------------------------------------------------
# feeds


class ReplayFeed:
    """A finished run's record: one snapshot, no changes, no injects."""

    def __init__(self, snapshot: dict[str, Any]) -> None:
        self._snapshot = snapshot

    def snapshot(self) -> dict[str, Any]:
        return self._snapshot

    async def act(self, request: Mapping[str, Any]) -> InjectAnswer:
        return InjectAnswer(False, "this is a replay of a finished run: nothing can be changed", 0)


class LiveFeed:
    """A live run: keeps everything the page may need and passes every change on as a delta."""

    def __init__(self, run: Run, meta: dict[str, Any]) -> None:
        self.run = run
        self.data = model.empty()
        self.data["meta"] = meta
        self.data["ended"] = False
        self._pending = model.empty()
        self._broadcast: Broadcast | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._revisions: set[int] = set()
        self.horizon = int(meta.get("horizon") or 0)

    def snapshot(self) -> dict[str, Any]:
        return self.data

    def _add(self, part: str, item: Any, key: str | None = None) -> None:
        if key is None:
            self.data[part].append(item)
            self._pending[part].append(item)
        else:
            self.data[part][key] = item
            self._pending[part][key] = item

    def start(self, broadcast: Broadcast) -> None:
        """Follow the run (what its queryables told :meth:`Run.open` first) and send deltas via ``broadcast``."""
        self._broadcast = broadcast
        run = self.run
        if run.regions_update is not None:
            self._regions(run.regions_update)
        for report in run.latest_plans.values():
            self._add("plans", model.plan_entry(report), report.agent)
        if run.hub_status is not None:
            self._add("hub", model.hub_entry(run.hub_status))
        pumps: list[tuple[Any, Callable[[Any], None]]] = [
            (run.states(), self._state), (run.plans(), lambda p: self._add("plans", model.plan_entry(p), p.agent)),
            (run.controls(), self._control), (run.regions(), self._regions),
            (run.hub(), lambda h: self._add("hub", model.hub_entry(h))), (run.events(), self._event)]
        self._tasks = [asyncio.create_task(self._pump(stream, handle)) for stream, handle in pumps]
        self._tasks.append(asyncio.create_task(self._flush_forever()))

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._flush()

    async def _pump(self, stream: Any, handle: Callable[[Any], None]) -> None:
        async for item in stream:
            try:
                handle(item)
            except Exception:  # one odd message must not stop the view
                log.exception("view: cannot show %r", type(item).__name__)

    def _state(self, state: Any) -> None:
        self._add("frames", model.frame_of(state))
        if (self.horizon and state.step >= self.horizon and not self.data["ended"]
                and all(s.step >= self.horizon for s in self.run.latest_states.values())
                and len(self.run.latest_states) >= len(self.data["meta"].get("agents") or ())):
            self.data["ended"] = self._pending["ended"] = True

    def _control(self, control: Any) -> None:
        self._add("agents", model.agent_entry(control), control.agent)
        if control.replan_s is not None:
            self._add("latency", [control.step, control.agent, round(1000 * control.replan_s, 1)])

    def _regions(self, update: Any) -> None:
        if update.revision in self._revisions:
            return
        self._revisions.add(update.revision)
        self._add("regions", model.regions_entry(update))

    def _event(self, event: Any) -> None:
        self._add("events", model.event_entry(event))

    async def _flush_forever(self) -> None:
        while True:
            await asyncio.sleep(FLUSH_S)
            self._flush()

    def _flush(self) -> None:
        pending = self._pending
        if not any(pending[k] for k in (*model.LISTS, *model.MAPS)) and "ended" not in pending:
            return
        self._pending = model.empty()
        if self._broadcast is not None:
            self._broadcast({"type": "delta", **pending})

    async def act(self, request: Mapping[str, Any]) -> InjectAnswer:
        """Carry out one of the page's edits through the run's inject path."""
        kind, region = request.get("kind"), request.get("region")
        if kind not in ("move", "add", "remove") or not isinstance(region, str):
            return InjectAnswer(False, "malformed request: needs kind move/add/remove and a region name",
                                self.run.revision)
        inject = self.run.inject
        try:
            if kind == "remove":
                return await inject.remove(region)
            shape = {k: _numbers(request[k], k) for k in ("to", "by", "box", "polygon") if request.get(k) is not None}
            if kind == "move":
                return await inject.move(region, **shape)
            return await inject.add(region, **shape)
        except (TypeError, ValueError) as err:
            return InjectAnswer(False, f"malformed request: {err}", self.run.revision)


def _numbers(value: Any, name: str) -> Any:
    """``value`` as floats (a list of numbers or of pairs), or a ValueError naming ``name``."""
    if not isinstance(value, list) or len(value) > 256:
        raise ValueError(f"{name} must be a list")
    if all(isinstance(v, list) for v in value):
        return [_numbers(v, name) for v in value]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise ValueError(f"{name} must hold finite numbers")
    return [float(v) for v in value]


# ---------------------------------------------------------------------------
# the server


class ViewServer:
    """Serves the page for ``feed`` on ``host:port`` (0: any free port) under ``/<token>/``."""

    def __init__(self, feed: Feed, host: str = "127.0.0.1", port: int = 0, token: str | None = None) -> None:
        self.feed = feed
        self.host = host
        self.port = port
        self.token = token or secrets.token_urlsafe(18)
        self._pages: set[asyncio.Queue[str | None]] = set()
        self._answering: set[asyncio.Task[None]] = set()
        self._runner: web.AppRunner | None = None
        self.url = ""

    def _app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_REQUEST_BYTES)
        base = f"/{self.token}"
        app.router.add_get(base, self._to_index)
        app.router.add_get(f"{base}/", self._file("index.html"))
        app.router.add_get(f"{base}/app.js", self._file("app.js"))
        app.router.add_get(f"{base}/style.css", self._file("style.css"))
        app.router.add_get(f"{base}/ws", self._websocket)
        return app

    @web.middleware
    async def _guard(self, request: web.Request,
                     handler: Callable[[web.Request], Awaitable[web.StreamResponse]]) -> web.StreamResponse:
        first = request.path.split("/")[1] if request.path.count("/") >= 1 else ""
        if not hmac.compare_digest(first.encode(), self.token.encode()):
            return web.Response(status=403, text="403 Forbidden: open the URL with the token that mtlplan printed\n")
        return await handler(request)

    async def _to_index(self, _request: web.Request) -> web.StreamResponse:
        raise web.HTTPFound(f"/{self.token}/")

    def _file(self, name: str) -> Callable[[web.Request], Awaitable[web.StreamResponse]]:
        path = STATIC / name
        kind = {"html": "text/html", "js": "text/javascript", "css": "text/css"}[name.rsplit(".", 1)[1]]

        async def serve(_request: web.Request) -> web.StreamResponse:
            return web.Response(body=path.read_bytes(), content_type=kind, charset="utf-8",
                                headers={"Cache-Control": "no-store"})

        return serve

    async def start(self) -> str:
        """Listen; returns the page's URL (with the token)."""
        self._runner = web.AppRunner(self._app(), access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server
        sockets = getattr(server, "sockets", None)
        if sockets:
            self.port = int(sockets[0].getsockname()[1])
        self.url = f"http://{self.host}:{self.port}/{self.token}/"
        return self.url

    async def stop(self) -> None:
        for queue in list(self._pages):
            queue.put_nowait(None)
        if self._runner is not None:
            await self._runner.cleanup()

    def broadcast(self, message: dict[str, Any]) -> None:
        """Send ``message`` to every open page (serialised once)."""
        if not self._pages:
            return
        text = json.dumps(message, separators=(",", ":"))
        for queue in list(self._pages):
            queue.put_nowait(text)

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=MAX_REQUEST_BYTES)
        await ws.prepare(request)
        outbox: asyncio.Queue[str | None] = asyncio.Queue()
        outbox.put_nowait(json.dumps({"type": "snapshot", **self.feed.snapshot()}, separators=(",", ":")))
        self._pages.add(outbox)
        writer = asyncio.create_task(self._write(ws, outbox))
        try:
            async for message in ws:
                if message.type != WSMsgType.TEXT:
                    continue
                task = asyncio.create_task(self._answer(message.data, outbox))
                self._answering.add(task)  # keep a reference until it is done (the loop holds only weak ones)
                task.add_done_callback(self._answering.discard)
        finally:
            self._pages.discard(outbox)
            outbox.put_nowait(None)
            await asyncio.gather(writer, return_exceptions=True)
        return ws

    async def _write(self, ws: web.WebSocketResponse, outbox: asyncio.Queue[str | None]) -> None:
        while (text := await outbox.get()) is not None:
            try:
                await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
            except (TimeoutError, ConnectionError, RuntimeError):
                break
        await ws.close()

    async def _answer(self, text: str, outbox: asyncio.Queue[str | None]) -> None:
        request_id: Any = None
        try:
            request = json.loads(text)
            if not isinstance(request, dict) or request.get("op") != "inject":
                raise ValueError("expected {\"op\": \"inject\", ...}")
            request_id = request.get("id")
            answer = await self.feed.act(request)
        except ValueError as err:  # json.JSONDecodeError is a ValueError
            answer = InjectAnswer(False, f"malformed request: {err}", 0)
        except Exception as err:  # a bug must cost one answer, not the page
            log.exception("view: request %.200r failed", text)
            answer = InjectAnswer(False, f"the view could not carry it out ({type(err).__name__}: {err})"[:500], 0)
        outbox.put_nowait(json.dumps({"type": "answer", "id": request_id, "applied": answer.applied,
                                      "reason": answer.reason, "revision": answer.revision}))
