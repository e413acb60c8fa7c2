"""Start the view: over a live run (in this loop, or on a thread beside ``mtlplan run``) or over a record."""
from __future__ import annotations

import asyncio
import json
import sys
import threading
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from deploy.client import connect
from deploy.view.model import meta_of, replay_snapshot
from deploy.view.server import LiveFeed, ReplayFeed, ViewServer
from spec.errors import MtlplanError
from spec.scenario import Scenario

Waiter = Callable[[], Awaitable[None]]


async def _forever() -> None:
    await asyncio.Event().wait()


async def serve_live(target: str | Path, scenario: Scenario, port: int = 0, endpoint: str | None = None,
                     on_url: Callable[[str], None] = print, until: Waiter = _forever) -> None:
    """Serve the live page of the run at ``target`` (run folder, or name + ``endpoint``) until ``until()`` returns."""
    async with connect(target, endpoint=endpoint, source="view") as run:
        feed = LiveFeed(run, meta_of(scenario, run.run, "live"))
        server = ViewServer(feed, port=port)
        url = await server.start()
        feed.start(server.broadcast)
        try:
            on_url(url)
            await until()
        finally:
            await feed.stop()
            await server.stop()


async def serve_replay(record_path: Path, port: int = 0, on_url: Callable[[str], None] = print,
                       until: Waiter = _forever) -> None:
    """Serve the replay page of a finished run's ``record.json`` until ``until()`` returns."""
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except ValueError as err:
        raise MtlplanError(f"{record_path}: not JSON ({err})") from None
    if not isinstance(record, dict):
        raise MtlplanError(f"{record_path}: not an mtlplan run record")
    server = ViewServer(ReplayFeed(replay_snapshot(record, str(record_path))), port=port)
    on_url(await server.start())
    try:
        await until()
    finally:
        await server.stop()


class ViewThread:
    """The live view on its own thread and event loop, beside a blocking ``Launcher.run()``."""

    def __init__(self, scenario: Scenario, port: int) -> None:
        self.scenario = scenario
        self.port = port
        self.url: str | None = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None

    def start(self, target: str | Path, endpoint: str | None = None, timeout_s: float = 30.0) -> str:
        """Connect to the run and listen; returns the page URL (raises what went wrong)."""
        self._thread = threading.Thread(target=self._main, args=(target, endpoint), name="mtlplan-view", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise MtlplanError(f"view: the page was not up within {timeout_s:g} s")
        if self.error is not None:
            raise MtlplanError(f"view: {self.error}")
        assert self.url is not None
        return self.url

    def _main(self, target: str | Path, endpoint: str | None) -> None:
        async def body() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = stop = asyncio.Event()

            def up(url: str) -> None:
                self.url = url
                self._ready.set()

            async def stopped() -> None:
                await stop.wait()

            await serve_live(target, self.scenario, self.port, endpoint, on_url=up, until=stopped)

        try:
            asyncio.run(body())
        except BaseException as err:  # noqa: BLE001 - reported by start() or stop(); the run itself goes on
            self.error = err
        finally:
            self._ready.set()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Close the pages, the server and the zenoh session; wait for the thread."""
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)


class LauncherView:
    """``mtlplan run --view``: starts the :class:`ViewThread` at the launcher's first watch tick
    (its router is up by then) and prints the URL; a view that cannot start is reported, the run goes on."""

    def __init__(self, scenario: Scenario, port: int) -> None:
        self.thread = ViewThread(scenario, port)
        self.started = False

    def on_tick(self, launcher: Any, _recorder: object) -> None:
        if self.started:
            return
        self.started = True
        try:
            url = self.thread.start(launcher.out_dir)  # its connection.json holds the run's credential
        except MtlplanError as err:
            print(f"mtlplan run: {err}; the run goes on without the view", file=sys.stderr, flush=True)
            return
        print(f"view: open {url}", flush=True)

    def stop(self) -> None:
        self.thread.stop()
