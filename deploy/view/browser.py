"""Drive a headless Chromium over the DevTools protocol (aiohttp websockets): the view's tests and benchmark.

Only a system ``chromium`` is used (Debian's package); nothing is downloaded.
"""
from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import re
import shutil
import signal
from pathlib import Path
from typing import Any

import aiohttp

from spec.errors import MtlplanError

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_browser() -> str | None:
    """The path of a Chromium-like browser on PATH, or None."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


class Page:
    """One tab: evaluate JavaScript, move the mouse, take screenshots."""

    def __init__(self, session: aiohttp.ClientSession, ws: aiohttp.ClientWebSocketResponse) -> None:
        self._session = session
        self._ws = ws
        self._ids = itertools.count(1)
        self._waiting: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self.console: list[str] = []  #: console messages and uncaught exceptions of the page
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        async for message in self._ws:
            if message.type != aiohttp.WSMsgType.TEXT:
                continue
            data = json.loads(message.data)
            future = self._waiting.pop(data.get("id", -1), None)
            if future is not None and not future.done():
                future.set_result(data)
            elif data.get("method") == "Runtime.exceptionThrown":
                self.console.append("exception: " + json.dumps(data["params"]["exceptionDetails"])[:2000])
            elif data.get("method") == "Runtime.consoleAPICalled":
                args = data["params"].get("args", [])
                self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in args))
        for future in self._waiting.values():
            if not future.done():
                future.set_exception(MtlplanError("the browser closed the page"))

    async def send(self, method: str, timeout: float = 30.0, **params: Any) -> dict[str, Any]:
        ident = next(self._ids)
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting[ident] = future
        await self._ws.send_str(json.dumps({"id": ident, "method": method, "params": params}))
        reply = await asyncio.wait_for(future, timeout)
        if "error" in reply:
            raise MtlplanError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    async def evaluate(self, expression: str) -> Any:
        """The JSON value of ``expression`` in the page (a thrown error raises here)."""
        result = await self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise MtlplanError(f"page error in {expression!r}: {result['exceptionDetails'].get('text')} "
                               f"{json.dumps(result['exceptionDetails'].get('exception', {}))[:500]}")
        return result.get("result", {}).get("value")

    async def wait_for(self, expression: str, timeout: float = 30.0, every: float = 0.05) -> Any:
        """Poll ``expression`` until it is truthy; returns its value (TimeoutError after ``timeout``)."""
        async def poll() -> Any:
            while not (value := await self.evaluate(expression)):
                await asyncio.sleep(every)
            return value

        try:
            return await asyncio.wait_for(poll(), timeout)
        except TimeoutError:
            raise AssertionError(f"the page never made {expression!r} true within {timeout:g} s; "
                                 f"console: {self.console[-5:]}") from None

    async def mouse(self, kind: str, x: float, y: float, buttons: int = 1) -> None:
        await self.send("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                        buttons=buttons if kind != "mouseReleased" else 0, clickCount=1)

    async def drag(self, start: tuple[float, float], end: tuple[float, float], steps: int = 8) -> None:
        """Press at ``start``, move to ``end`` in ``steps``, release (CSS pixels)."""
        await self.mouse("mouseMoved", *start, buttons=0)
        await self.mouse("mousePressed", *start)
        for i in range(1, steps + 1):
            f = i / steps
            await self.mouse("mouseMoved", start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1]))
        await self.mouse("mouseReleased", *end)

    async def click(self, x: float, y: float) -> None:
        await self.mouse("mouseMoved", x, y, buttons=0)
        await self.mouse("mousePressed", x, y)
        await self.mouse("mouseReleased", x, y)

    async def screenshot(self, path: Path) -> Path:
        data = await self.send("Page.captureScreenshot", format="png")
        path.write_bytes(base64.b64decode(data["data"]))
        return path

    async def close(self) -> None:
        await self._ws.close()
        self._reader.cancel()


class Browser:
    """A headless Chromium with a DevTools endpoint; ``async with Browser(profile_dir) as b``."""

    def __init__(self, profile: Path, width: int = 1400, height: int = 800) -> None:
        self.profile = profile
        self.size = (width, height)
        self._proc: asyncio.subprocess.Process | None = None
        self._session: aiohttp.ClientSession | None = None
        self._http = ""
        self._drain: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Browser:
        binary = find_browser()
        if binary is None:
            raise MtlplanError("no chromium on PATH (apt-get install chromium)")
        self._proc = await asyncio.create_subprocess_exec(
            binary, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--mute-audio",
            "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1", f"--user-data-dir={self.profile}",
            f"--window-size={self.size[0]},{self.size[1]}", "about:blank",
            stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
            start_new_session=True)
        try:
            self._http = await asyncio.wait_for(self._devtools_address(), 60.0)
        except BaseException:
            await self._kill()
            raise
        self._session = aiohttp.ClientSession()
        return self

    async def _devtools_address(self) -> str:
        assert self._proc is not None and self._proc.stderr is not None
        seen: list[str] = []
        while line := (await self._proc.stderr.readline()).decode(errors="replace"):
            seen.append(line)
            found = re.search(r"DevTools listening on ws://([^/]+)/", line)
            if found:
                self._drain = asyncio.create_task(self._drain_stderr())
                return f"http://{found.group(1)}"
        raise MtlplanError("chromium ended before it listened: " + "".join(seen[-5:]))

    async def _drain_stderr(self) -> None:
        assert self._proc is not None and self._proc.stderr is not None
        while await self._proc.stderr.readline():
            pass

    async def open(self, url: str) -> Page:
        """A new tab showing ``url``, with console capture on."""
        assert self._session is not None
        async with self._session.put(f"{self._http}/json/new?about:blank") as reply:
            target = await reply.json(content_type=None)
        ws = await self._session.ws_connect(target["webSocketDebuggerUrl"], max_msg_size=64 * 1024 * 1024)
        page = Page(self._session, ws)
        await page.send("Runtime.enable")
        await page.send("Page.enable")
        await page.send("Emulation.setDeviceMetricsOverride", width=self.size[0], height=self.size[1],
                        deviceScaleFactor=1, mobile=False)
        await page.send("Page.navigate", url=url)
        return page

    async def status_of(self, url: str) -> int:
        """The HTTP status the server answers ``url`` with (plain GET, no browser)."""
        assert self._session is not None
        async with self._session.get(url, allow_redirects=False) as reply:
            return reply.status

    async def _kill(self) -> None:
        if self._proc is not None and self._proc.returncode is None:
            group = self._proc.pid  # its own session: the renderers and helpers go with it
            os.killpg(group, signal.SIGTERM)
            try:
                await asyncio.wait_for(self._proc.wait(), 10.0)
            except TimeoutError:
                os.killpg(group, signal.SIGKILL)
                await self._proc.wait()

    async def __aexit__(self, *_exc: object) -> None:
        if self._session is not None:
            await self._session.close()
        await self._kill()
        if self._drain is not None:
            self._drain.cancel()
