"""Watch and steer a running mtlplan run from asyncio code.

::

    import asyncio
    from deploy.client import connect

    async def main() -> None:
        async with connect("runs/20260101-120000-default") as run:
            async for state in run.states():
                if state.step == 10:
                    answer = await run.inject.move("wp1", to=(3.0, 3.5))
                    print(answer.applied, answer.reason)
                    break

    asyncio.run(main())

:func:`connect` opens one zenoh client session on the run's router (read from
the run folder's ``connection.json``, or given as ``run`` name + ``endpoint``).
Zenoh delivers samples on its own threads; each callback only hands the raw
payload to the event loop with ``loop.call_soon_threadsafe``, and decoding,
fan-out and every zenoh call that blocks (open, query, publish, close) happen
in the loop or in its default executor, so the loop never blocks.  Each
stream (:meth:`Run.states`, :meth:`Run.plans`, ...) buffers the newest
:data:`STREAM_BUFFER` messages for its reader and ends when the run is closed;
leaving the ``async with`` block closes the session (a session with callback
subscribers that is left open hangs the interpreter's exit).
"""
from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from deploy.injecting import send_inject
from deploy.rundir import newest_run_dir, read_run_info
from spec.errors import GeometryError, MtlplanError, UsageError, WireError
from spec.geometry import Polytope
from spec.health import HubEvent
from spec.keys import Keys, name_problem
from spec.kinds import RegionChange
from spec.messages import InjectAnswer, PlanReport
from spec.transport import ZenohTransport, build_config
from spec.wire import AgentState, Control, HubStatus, InjectCommand, RegionsUpdate, decode

log = logging.getLogger("mtlplan.client")

T = TypeVar("T")

#: messages a stream keeps for a reader that falls behind (older ones are dropped and counted)
STREAM_BUFFER = 10_000
#: seconds to wait for the env's answer to an inject (it answers once the step that applies it is out)
DEFAULT_TIMEOUT_S = 10.0


# ---------------------------------------------------------------------------
# what a connection needs


@dataclass(frozen=True)
class RunTarget:
    """Where a run is: its name (the key prefix), its router endpoint, and how to make a zenoh client config."""

    run: str
    endpoint: str
    make_config: Callable[[], Any]  # -> zenoh.Config (a fresh one per session: zenoh.open consumes it)
    secure: bool = False
    folder: Path | None = None


def resolve_target(target: str | Path | None, endpoint: str | None = None) -> RunTarget:
    """A :class:`RunTarget` from a run folder (its ``connection.json``, credential included) or, for a run
    started with ``--open`` or elsewhere, a run name plus its router ``endpoint``.

    ``None`` means the folder of the run started last from here (under ``runs/``).
    """
    if endpoint is not None:
        if target is None:
            raise MtlplanError("connect: give the run name together with its endpoint")
        problem = name_problem("run name", str(target))
        if problem is not None:
            raise UsageError("connect", "", problem)
        return RunTarget(str(target), endpoint, lambda: build_config(connect=[endpoint], mode="client",
                                                              multicast_scouting=False))
    info = read_run_info(Path(target) if target is not None else newest_run_dir())
    return RunTarget(info.run, info.endpoint, info.zenoh_config, info.secure, info.folder)


# ---------------------------------------------------------------------------
# what the streams carry


@dataclass(frozen=True)
class RunEvent:
    """Something that happened in the run, as the view's event log shows it.

    ``kind``: ``regions_changed`` (cause, revision), ``reassigned`` (assignment,
    previous), ``deadline_missed`` (agent, plan_step), ``touching`` (agent,
    regions the body overlaps now), ``contact`` (time, against robot/wall/solid,
    agents, other, x, y: a contact that began), ``joined`` / ``lost`` (role, id: a
    liveliness token came or went), ``inject`` (action, region, applied, reason:
    an inject sent by this client) and the hub's membership decisions
    (``team_changed``, ``task_unsatisfiable``, ``task_restored``, ``resumed``).
    """

    step: int
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


class Stream(Generic[T], AsyncIterator[T]):
    """An async iterator over one kind of message; it ends when its run is closed."""

    def __init__(self, unregister: Callable[[Stream[T]], None], accept: Callable[[T], bool] | None = None) -> None:
        self._items: deque[T] = deque(maxlen=STREAM_BUFFER)
        self._wake = asyncio.Event()
        self._closed = False
        self._unregister = unregister
        self._accept = accept
        self.dropped = 0  #: messages lost because the reader fell more than STREAM_BUFFER behind

    def _push(self, item: T) -> None:
        if self._closed or (self._accept is not None and not self._accept(item)):
            return
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)
        self._wake.set()

    def _end(self) -> None:
        self._closed = True
        self._items.clear()  # a closed run has nothing more to say, buffered or not
        self._wake.set()

    def __aiter__(self) -> Stream[T]:
        return self

    async def __anext__(self) -> T:
        while not self._items:
            if self._closed:
                raise StopAsyncIteration
            self._wake.clear()
            await self._wake.wait()
        return self._items.popleft()

    async def aclose(self) -> None:
        """Stop receiving (a ``break`` out of ``async for`` leaves the stream registered until the run closes)."""
        self._end()
        self._unregister(self)


# ---------------------------------------------------------------------------
# the run


class Injector:
    """``run.inject``: change the run's world; every call returns the environment's :class:`InjectAnswer`."""

    def __init__(self, run: Run) -> None:
        self._run = run

    async def move(self, region: str, *, to: Sequence[float] | None = None, by: Sequence[float] | None = None,
                   box: Sequence[float] | None = None, polygon: Sequence[Sequence[float]] | None = None,
                   timeout: float = DEFAULT_TIMEOUT_S) -> InjectAnswer:
        """Move ``region``: its centre ``to=(x, y)``, shifted ``by=(dx, dy)``, or replaced by ``box=(x0, x1, y0, y1)``
        or a convex ``polygon=[(x, y), ...]``."""
        if sum(v is not None for v in (to, by, box, polygon)) != 1:
            return self._refused("move needs exactly one of to=, by=, box=, polygon=")
        current = self._run.current_regions().get(region)
        if current is None and (to is not None or by is not None):
            return self._refused(f"there is no region named {region!r} to shift")
        if current is not None and (to is not None or by is not None):
            offset = (np.asarray(to, float) - current.center) if to is not None else np.asarray(by, float)
            if offset.shape != (2,) or not np.isfinite(offset).all():
                return self._refused(f"move {region}: to/by must be two finite numbers")
            shape: Polytope | str = current.translate(offset)
        else:
            shape = _shape(box, polygon)
        return await self._send("move", region, shape, timeout)

    async def add(self, region: str, *, box: Sequence[float] | None = None,
                  polygon: Sequence[Sequence[float]] | None = None,
                  timeout: float = DEFAULT_TIMEOUT_S) -> InjectAnswer:
        """Add a new region ``box=(x0, x1, y0, y1)`` or convex ``polygon=[(x, y), ...]``."""
        if (box is None) == (polygon is None):
            return self._refused("add needs exactly one of box=, polygon=")
        problem = name_problem("region name", region)
        if problem is not None:
            return self._refused(problem)
        return await self._send("add", region, _shape(box, polygon), timeout)

    async def remove(self, region: str, *, timeout: float = DEFAULT_TIMEOUT_S) -> InjectAnswer:
        """Remove ``region``."""
        return await self._send("remove", region, None, timeout)

    def _refused(self, reason: str) -> InjectAnswer:
        return InjectAnswer(False, reason, 0)

    async def _send(self, kind: RegionChange, region: str, shape: Polytope | str | None,
                    timeout: float) -> InjectAnswer:
        if isinstance(shape, str):  # the shape itself was refused (not convex, malformed)
            answer = self._refused(shape)
        else:
            answer = await self._run._inject(InjectCommand(kind, region, shape, source=self._run.source), timeout)
        self._run._emit_event(RunEvent(self._run.step, "inject", {
            "action": kind, "region": region, "applied": answer.applied, "reason": answer.reason,
            "revision": answer.revision, "source": self._run.source}))
        return answer


def _shape(box: Sequence[float] | None, polygon: Sequence[Sequence[float]] | None) -> Polytope | str:
    """The polytope of ``box=(x0, x1, y0, y1)`` or ``polygon``; a refusal text when it is not a valid convex set."""
    try:
        if box is not None:
            x0, x1, y0, y1 = (float(v) for v in box)
            if not all(math.isfinite(v) for v in (x0, x1, y0, y1)):
                return "the box has a number that is not finite"
            if not (x0 < x1 and y0 < y1):
                return f"the box x [{x0:g}, {x1:g}] y [{y0:g}, {y1:g}] is empty (need x0 < x1 and y0 < y1)"
            return Polytope.box([x0, y0], [x1, y1])
        return Polytope.polygon(np.asarray(polygon, float))
    except GeometryError as err:
        return str(err)
    except (TypeError, ValueError) as err:
        return f"the shape is malformed ({err})"


class Run:
    """A live connection to one run; create it with :func:`connect`.

    The newest message of each kind is kept (:attr:`regions_update`,
    :attr:`latest_states`, :attr:`latest_plans`, :attr:`latest_controls`,
    :attr:`hub_status`); :attr:`step` is the newest step any state had.
    """

    def __init__(self, target: RunTarget, source: str = "client") -> None:
        self.target = target
        self.keys = Keys(target.run)
        self.source = source  #: the ``source`` of this client's injects (the env's regions cause names it)
        self.inject = Injector(self)
        self.regions_update: RegionsUpdate | None = None
        self.latest_states: dict[str, AgentState] = {}
        self.latest_plans: dict[str, PlanReport] = {}
        self.latest_controls: dict[str, Control] = {}
        self.hub_status: HubStatus | None = None
        self.alive: set[tuple[str, str]] = set()
        self.malformed = 0  #: payloads that did not decode (dropped)
        self._streams: dict[str, set[Stream[Any]]] = {}
        self._transport: ZenohTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False
        self._touching: dict[str, tuple[str, ...]] = {}
        self._contacts: set[tuple[Any, ...]] = set()

    @property
    def run(self) -> str:
        return self.target.run

    @property
    def step(self) -> int:
        return max((s.step for s in self.latest_states.values()), default=0)

    @property
    def revision(self) -> int:
        return self.regions_update.revision if self.regions_update else 0

    def current_regions(self) -> dict[str, Polytope]:
        return dict(self.regions_update.regions) if self.regions_update else {}

    # -- life cycle

    async def open(self) -> Run:
        """Open the session, subscribe, and fetch what the run's queryables know (regions, plans, hub status)."""
        self._loop = asyncio.get_running_loop()
        try:
            self._transport = await self._blocking(lambda: ZenohTransport(self.target.make_config()))
        except MtlplanError as err:
            raise MtlplanError(f"connect: run {self.run}'s router at {self.target.endpoint} does not answer "
                               f"(has the run ended?): {err}") from None
        t, k = self._transport, self.keys
        for key_expr, kind in ((k.all_states, "state"), (k.regions, "regions"), (k.all_plans, "plan"),
                               (k.all_controls, "control"), (k.hub_status, "hub_status"),
                               (k.hub_event, "hub_event")):
            t.subscribe(key_expr, self._bridge(kind))
        t.subscribe_liveliness(k.all_alive(), self._bridge_alive, history=True)
        for key_expr, kind in ((k.regions, "regions"), (k.all_plans, "plan"), (k.hub_status, "hub_status")):
            for key, payload in await self._blocking(t.query, key_expr, 2.0):
                self._on_sample(kind, key, payload)
        return self

    async def close(self) -> None:
        """End every stream and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for streams in self._streams.values():
            for stream in streams:
                stream._end()
        self._streams.clear()
        if self._transport is not None:
            await self._blocking(self._transport.close)

    async def __aenter__(self) -> Run:
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()

    async def _blocking(self, fn: Callable[..., T], *args: Any) -> T:
        assert self._loop is not None
        return await self._loop.run_in_executor(None, fn, *args)

    # -- streams

    def _stream(self, kind: str, accept: Callable[[Any], bool] | None = None) -> Stream[Any]:
        if self._closed:
            raise MtlplanError(f"run {self.run}: the connection is closed")
        stream: Stream[Any] = Stream(lambda s: self._streams.get(kind, set()).discard(s), accept)
        self._streams.setdefault(kind, set()).add(stream)
        return stream

    def states(self, agent: str | None = None) -> Stream[AgentState]:
        """Every robot's measured state at every step (or only ``agent``'s)."""
        return self._stream("state", None if agent is None else (lambda s: s.agent == agent))

    def plans(self, agent: str | None = None) -> Stream[PlanReport]:
        """Every plan report an agent sends (its whole trajectory from ``from_step``)."""
        return self._stream("plan", None if agent is None else (lambda p: p.agent == agent))

    def controls(self, agent: str | None = None) -> Stream[Control]:
        """Every control an agent sends (status, robustness, re-plan latency of the step)."""
        return self._stream("control", None if agent is None else (lambda c: c.agent == agent))

    def regions(self) -> Stream[RegionsUpdate]:
        """The regions whenever they change (the first item is the current set when known)."""
        stream: Stream[RegionsUpdate] = self._stream("regions")
        if self.regions_update is not None:
            stream._push(self.regions_update)
        return stream

    def hub(self) -> Stream[HubStatus]:
        """The hub's per-step status (group robustness, assignment, note)."""
        return self._stream("hub_status")

    def events(self) -> Stream[RunEvent]:
        """Regions changes, re-assignments, missed deadlines, contacts, processes coming and going, injects."""
        return self._stream("event")

    # -- from zenoh threads into the loop

    def _bridge(self, kind: str) -> Callable[[str, bytes], None]:
        def on_sample(key: str, payload: bytes) -> None:  # on a zenoh thread: hand over, nothing else
            self._call_in_loop(self._on_sample, kind, key, payload)

        return on_sample

    def _bridge_alive(self, key: str, alive: bool) -> None:
        self._call_in_loop(self._on_alive, key, alive)

    def _call_in_loop(self, fn: Callable[..., None], *args: Any) -> None:
        loop = self._loop
        if loop is None or self._closed or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed between the check and the call
            pass

    # -- in the loop

    def _on_sample(self, kind: str, key: str, payload: bytes) -> None:
        if self._closed:
            return
        try:
            self.keys.parse(key)
            message: object = decode(payload, _TYPES[kind])
        except WireError as err:
            self.malformed += 1
            log.warning("dropped a message on %s: %s", key, err)
            return
        getattr(self, f"_got_{kind}")(message)
        self._publish(kind, message)

    def _publish(self, kind: str, message: Any) -> None:
        for stream in list(self._streams.get(kind, ())):
            stream._push(message)

    def _emit_event(self, event: RunEvent) -> None:
        self._publish("event", event)

    def _got_state(self, state: AgentState) -> None:
        self.latest_states[state.agent] = state
        before = self._touching.get(state.agent, ())
        if state.touching != before:
            self._touching[state.agent] = state.touching
            if state.touching:
                self._emit_event(RunEvent(state.step, "touching", {"agent": state.agent,
                                                                   "regions": list(state.touching)}))
        for when, kind, other, x, y in getattr(state, "contacts", ()):  # contacts that began during the step
            pair = tuple(sorted((state.agent, other))) if kind == "robot" else (state.agent, other)
            key = (round(when, 6), kind, *pair)
            if key not in self._contacts:
                self._contacts.add(key)
                self._emit_event(RunEvent(max(0, state.step - 1), "contact", {
                    "time": when, "against": kind, "agents": list(pair) if kind == "robot" else [state.agent],
                    "other": pair[1] if kind == "robot" else other, "x": x, "y": y}))

    def _got_regions(self, update: RegionsUpdate) -> None:
        if self.regions_update is not None and update.revision < self.regions_update.revision:
            return  # an older answer to our query, overtaken by a live update
        fresh = self.regions_update is None or update.revision != self.regions_update.revision
        self.regions_update = update
        if fresh and update.revision > 0:
            self._emit_event(RunEvent(update.step, "regions_changed",
                                      {"cause": update.cause, "revision": update.revision,
                                       "regions": sorted(update.regions)}))

    def _got_plan(self, report: PlanReport) -> None:
        self.latest_plans[report.agent] = report

    def _got_control(self, control: Control) -> None:
        self.latest_controls[control.agent] = control
        if control.late:
            self._emit_event(RunEvent(control.step, "deadline_missed",
                                      {"agent": control.agent, "plan_step": control.plan_step}))

    def _got_hub_status(self, status: HubStatus) -> None:
        previous = self.hub_status
        self.hub_status = status
        if previous is not None and previous.assignment and status.assignment != previous.assignment:
            self._emit_event(RunEvent(status.step, "reassigned", {"assignment": dict(status.assignment),
                                                                  "previous": dict(previous.assignment)}))

    def _got_hub_event(self, event: HubEvent) -> None:
        self._emit_event(RunEvent(event.step, event.kind, {"agents": list(event.agents), "detail": event.detail}))

    def _on_alive(self, key: str, alive: bool) -> None:
        if self._closed:
            return
        try:
            parsed = self.keys.parse(key)
        except WireError:
            self.malformed += 1
            return
        who = (parsed.role or "", parsed.ident or "")
        (self.alive.add if alive else self.alive.discard)(who)
        self._emit_event(RunEvent(self.step, "joined" if alive else "lost", {"role": who[0], "id": who[1]}))

    # -- injects

    async def _inject(self, command: InjectCommand, timeout: float) -> InjectAnswer:
        """Send ``command`` to the env (a query on ``env/inject``, in the executor) and return its answer.

        When it was applied, :meth:`current_regions` shows it by the time this returns: the env's answer
        and its regions update travel apart, so the update (revision >= the answer's) is awaited too.
        """
        assert self._transport is not None
        updates = self._stream("regions")  # before sending: the update may overtake the answer
        try:
            try:
                answer = await self._blocking(send_inject, self._transport, self.keys, command, timeout)
            except MtlplanError as err:  # nobody answered: the run has ended, or its env is restarting
                return InjectAnswer(False, str(err), 0)
            if answer.applied:
                await self._caught_up(updates, answer.revision, timeout)
            return answer
        finally:
            await updates.aclose()

    async def _caught_up(self, updates: Stream[RegionsUpdate], revision: int, timeout: float) -> None:
        """Wait until the regions of ``revision`` (or later) arrived; ask the env's queryable if they do not."""
        async def scan() -> None:
            while self.revision < revision:
                await updates.__anext__()

        try:
            await asyncio.wait_for(scan(), min(timeout, 2.0))
        except (TimeoutError, StopAsyncIteration):
            assert self._transport is not None
            for key, payload in await self._blocking(self._transport.query, self.keys.regions, 2.0):
                self._on_sample("regions", key, payload)


_TYPES: dict[str, type] = {"state": AgentState, "regions": RegionsUpdate, "plan": PlanReport,
                           "control": Control, "hub_status": HubStatus, "hub_event": HubEvent}


class _Connecting:
    """What :func:`connect` returns: ``async with connect(...) as run`` or ``run = await connect(...)``."""

    def __init__(self, target: str | Path | None, endpoint: str | None, source: str) -> None:
        self._args = (target, endpoint, source)
        self._run: Run | None = None

    async def _open(self) -> Run:
        target, endpoint, source = self._args
        resolved = await asyncio.get_running_loop().run_in_executor(None, resolve_target, target, endpoint)
        run = Run(resolved, source)
        try:
            return await run.open()
        except BaseException:
            await run.close()
            raise

    def __await__(self):
        return self._open().__await__()

    async def __aenter__(self) -> Run:
        self._run = await self._open()
        return self._run

    async def __aexit__(self, *_exc: object) -> None:
        if self._run is not None:
            await self._run.close()


def connect(target: str | Path | None = None, *, endpoint: str | None = None, source: str = "client") -> _Connecting:
    """Connect to a run: ``target`` is its folder (``runs/<name>``, holding ``connection.json``), or its
    name together with ``endpoint`` (e.g. ``tcp/127.0.0.1:7447``); ``None`` is the newest run folder.

    ``source`` tags this client's injects (the env's regions update names it as the cause).
    """
    return _Connecting(target, endpoint, source)


__all__ = ("InjectAnswer", "Run", "RunEvent", "RunTarget", "Stream", "connect", "resolve_target")
