"""The publish/subscribe transport every mtlplan process talks through.

:class:`Transport` is the small protocol the process shells use: ``publish``,
``subscribe``, liveliness tokens and their subscription, ``queryable`` and
``query``, ``wait_matching``.  :class:`ZenohTransport` implements it on an
eclipse-zenoh session; :class:`MemoryBus` / :class:`MemoryTransport` is an
in-process double with the same semantics (callbacks run on a delivery thread,
never inside ``publish``; liveliness tokens vanish when their transport
closes; key matching is zenoh's own) for tests.

Connection flags follow zenoh's tools: ``--connect``, ``--listen``,
``--mode``, ``--config``; :func:`build_config` turns them into a ``zenoh.Config``.
"""
from __future__ import annotations

import argparse
import json
import logging
import queue
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import zenoh

from spec.errors import MtlplanError

log = logging.getLogger("mtlplan.transport")

DataCallback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]
QueryHandler = Callable[[str], "bytes | None"]
#: ``(key, query payload, reply)``: ``reply(bytes)`` may be called later, from any thread, at most once
Responder = Callable[[str, bytes, Callable[[bytes], None]], None]

DEFAULT_LEASE_MS = 1000
DEFAULT_CONNECT_TIMEOUT_S = 30.0
#: zenoh's shared-memory transport (on by default, for payloads above 3 KB between processes of one host) hands
#: a receiver a reference into its publisher's pool; a receiver stalled for a few seconds (an overloaded machine,
#: SIGSTOP) may then read a chunk the publisher has reused meanwhile: another message's bytes under its key
#: (tests/stall_repro.py).  It stays off.
SHARED_MEMORY_OFF = ("transport/shared_memory/enabled", "false")


class Handle(Protocol):
    def undeclare(self) -> None: ...


class Transport(Protocol):
    """What a process shell needs from the network."""

    def publish(self, key: str, payload: bytes) -> None: ...
    def subscribe(self, key_expr: str, callback: DataCallback) -> Handle: ...
    def declare_token(self, key: str) -> Handle: ...
    def subscribe_liveliness(self, key_expr: str, callback: AliveCallback, history: bool = True) -> Handle: ...
    def queryable(self, key: str, handler: QueryHandler) -> Handle: ...
    def query(self, key_expr: str, timeout_s: float = 1.0,
              payload: bytes | None = None) -> list[tuple[str, bytes]]: ...
    def responder(self, key: str, handler: Responder) -> Handle: ...
    def wait_matching(self, key: str, timeout_s: float) -> bool: ...
    def close(self) -> None: ...


def _guarded(callback: Callable[..., None], what: str) -> Callable[..., None]:
    """Callbacks must never raise into the transport: log the failure and go on."""

    def run(*args: Any) -> None:
        try:
            callback(*args)
        except Exception:  # a shell bug must not kill the network thread
            log.exception("callback for %s failed", what)

    return run


# ---------------------------------------------------------------------------
# zenoh


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    """Add zenoh's usual connection flags to a command's parser."""
    group = parser.add_argument_group("zenoh connection")
    group.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/192.168.1.5:7447 (repeatable)")
    group.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    group.add_argument("-m", "--mode", choices=("peer", "client", "router"), default=None,
                       help="zenoh session mode (default: peer, or the config file's)")
    group.add_argument("-c", "--config", type=Path, default=None, metavar="FILE",
                       help="zenoh JSON5 configuration file (flags given here override it; zenoh's shared "
                            "memory stays off)")
    group.add_argument("--no-multicast-scouting", action="store_true",
                       help="do not discover peers by UDP multicast")


def build_config(
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    mode: str | None = None,
    config_file: Path | None = None,
    multicast_scouting: bool | None = None,
    lease_ms: int | None = DEFAULT_LEASE_MS,
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
) -> zenoh.Config:
    """A zenoh.Config from a JSON5 file (if any) overridden by the flags.

    ``lease_ms`` (default 1 s) bounds how long a killed process' liveliness
    tokens outlive it; it is applied only when no config file is given.
    Endpoints given with ``connect`` are retried for ``connect_timeout_s``
    (a robot may boot before its router).  Zenoh's shared memory is off in
    every config, a file's included (see :data:`SHARED_MEMORY_OFF`).
    """
    try:
        if config_file is not None:
            if not config_file.is_file():
                raise MtlplanError(f"zenoh config file {config_file} does not exist")
            config = zenoh.Config.from_file(str(config_file))
        else:
            config = zenoh.Config()
            if lease_ms is not None:
                config.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
        config.insert_json5(*SHARED_MEMORY_OFF)
        if mode is not None:
            config.insert_json5("mode", json.dumps(mode))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
            config.insert_json5("connect/timeout_ms", str(int(connect_timeout_s * 1000)))
        if listen:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if multicast_scouting is not None:
            config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    except zenoh.ZError as exc:
        where = f"zenoh config {config_file}" if config_file else "zenoh connection flags"
        raise MtlplanError(f"{where}: {_zerror_text(exc)}") from None
    return config


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return build_config(
        connect=args.connect, listen=args.listen, mode=args.mode, config_file=args.config,
        multicast_scouting=False if args.no_multicast_scouting else None,
    )


def _zerror_text(exc: BaseException) -> str:
    """Zenoh's error text without its Rust wrapping (``Json5Err(Message { msg: "..." })``, source paths)."""
    text = str(exc)
    found = re.search(r'msg: "(.*?)(?: at /[^"]*)?"', text)
    if found:
        text = found.group(1)
    return text.split(" at /")[0].strip()


def _open_failure(text: str) -> str:
    """One sentence for a session that would not open; a port already taken is named as such."""
    busy = re.search(r"bound to (\S+): \[.*Address already in use", text)
    if busy:
        return (f"cannot listen on {busy.group(1)}: the address is already in use "
                "(is another mtlplan process or zenoh router listening there?)")
    return f"cannot open zenoh session: {text}"


#: a client that has not reached its router after this long says so (and again every RETRY_NOTICE_S)
FIRST_NOTICE_S = 1.0
RETRY_NOTICE_S = 5.0
#: one connection attempt of a client lasts at most this long (then it is tried again)
ATTEMPT_MS = 1000


def _opened_in_thread(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open`` on a helper thread while this one waits in short sleeps: a signal handler (Ctrl-C,
    SIGTERM) runs at once instead of after zenoh's connect timeout, and the process ends within one
    attempt (:data:`ATTEMPT_MS`).  Raises what ``zenoh.open`` raised."""
    outcome: list[Any] = []
    worker = threading.Thread(target=lambda: outcome.append(_try_open(config)), name="zenoh-open", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.05)
    except BaseException:  # a signal: let zenoh end this attempt (at most ATTEMPT_MS), exiting under it aborts
        worker.join(ATTEMPT_MS / 1000 + 0.5)
        if outcome and isinstance(outcome[0], zenoh.Session):
            outcome[0].close()
        raise
    if isinstance(outcome[0], BaseException):
        raise outcome[0]
    return outcome[0]


def _try_open(config: zenoh.Config) -> zenoh.Session | BaseException:
    try:
        return zenoh.open(config)
    except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread, which re-raises it
        return exc


def _json_setting(config: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(config.get_json(key))
    except (zenoh.ZError, ValueError, TypeError):
        return None


def open_session(config: zenoh.Config, patience_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> zenoh.Session:
    """Open a zenoh session; a client that cannot reach its router says so within a few seconds, keeps
    trying (one attempt per :data:`ATTEMPT_MS`) for ``patience_s`` and then gives up with one sentence.
    A signal stops the waiting at once."""
    endpoints = _json_setting(config, "connect/endpoints") or []
    if _json_setting(config, "mode") != "client" or not endpoints:
        try:
            return _opened_in_thread(config)
        except zenoh.ZError as exc:
            raise MtlplanError(_open_failure(_zerror_text(exc))) from None
    config.insert_json5("connect/timeout_ms", str(ATTEMPT_MS))
    where = ", ".join(map(str, endpoints))
    started = time.monotonic()
    next_notice = started + FIRST_NOTICE_S
    while True:
        try:
            return _opened_in_thread(config)
        except zenoh.ZError as exc:
            text = _zerror_text(exc)
            if "nable to connect" not in text:  # not a missing router: a bad config, a refused credential...
                raise MtlplanError(_open_failure(text)) from None
        now = time.monotonic()
        if now - started >= patience_s:
            raise MtlplanError(f"cannot reach the zenoh router at {where} within {patience_s:.0f} s "
                               "(is the run still going, and is this its credential?)")
        if now >= next_notice:
            log.warning("no zenoh router answers at %s yet (%.0f s); still trying for %.0f s more "
                        "(Ctrl-C stops)", where, now - started, patience_s - (now - started))
            next_notice = now + RETRY_NOTICE_S


class ZenohTransport:
    """:class:`Transport` on one zenoh session; ``close()`` undeclares everything and closes it."""

    def __init__(self, config: zenoh.Config, patience_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> None:
        self.session = open_session(config, patience_s)
        self._handles: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def __enter__(self) -> ZenohTransport:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = pub
            return pub

    def publish(self, key: str, payload: bytes) -> None:
        self._publisher(key).put(payload)

    def wait_matching(self, key: str, timeout_s: float) -> bool:
        """Block until some subscriber matches ``key`` (a put before that may be lost)."""
        pub = self._publisher(key)
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def subscribe(self, key_expr: str, callback: DataCallback) -> Handle:
        run = _guarded(callback, key_expr)
        sub = self.session.declare_subscriber(
            key_expr, lambda s: run(str(s.key_expr), s.payload.to_bytes()))
        self._handles.append(sub)
        return sub

    def declare_token(self, key: str) -> Handle:
        token = self.session.liveliness().declare_token(key)
        self._handles.append(token)
        return token

    def subscribe_liveliness(self, key_expr: str, callback: AliveCallback, history: bool = True) -> Handle:
        run = _guarded(callback, key_expr)
        sub = self.session.liveliness().declare_subscriber(
            key_expr, lambda s: run(str(s.key_expr), s.kind == zenoh.SampleKind.PUT), history=history)
        self._handles.append(sub)
        return sub

    def queryable(self, key: str, handler: QueryHandler) -> Handle:
        def answer(q: zenoh.Query) -> None:
            try:
                payload = handler(str(q.key_expr))
                if payload is not None:
                    q.reply(key, payload)
            except Exception:
                log.exception("queryable %s failed", key)
            finally:
                q.drop()

        qbl = self.session.declare_queryable(key, answer)
        self._handles.append(qbl)
        return qbl

    def responder(self, key: str, handler: Responder) -> Handle:
        """A queryable whose answer may come later: ``handler`` gets the query's payload and a ``reply``
        callable (any thread, once); a query never replied to is answered with nothing when it times out."""

        def answer(q: zenoh.Query) -> None:
            done = threading.Lock()

            def reply(payload: bytes) -> None:
                if not done.acquire(blocking=False):
                    return
                try:
                    q.reply(key, payload)
                except zenoh.ZError as exc:  # the asker gave up meanwhile
                    log.info("reply on %s not sent: %s", key, _zerror_text(exc))
                finally:
                    q.drop()

            data = q.payload.to_bytes() if q.payload is not None else b""
            try:
                handler(str(q.key_expr), data, reply)
            except Exception:
                log.exception("responder %s failed", key)
                if done.acquire(blocking=False):  # not answered: let the asker's wait end now
                    q.drop()

        qbl = self.session.declare_queryable(key, answer)
        self._handles.append(qbl)
        return qbl

    def query(self, key_expr: str, timeout_s: float = 1.0,
              payload: bytes | None = None) -> list[tuple[str, bytes]]:
        replies = self.session.get(key_expr, timeout=timeout_s, payload=payload)
        out = []
        for reply in replies:
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return out

    def close(self) -> None:
        if self.session.is_closed():
            return
        for handle in reversed(self._handles):
            try:
                handle.undeclare()
            except zenoh.ZError:
                pass
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        self._handles.clear()
        self._publishers.clear()
        self.session.close()


# ---------------------------------------------------------------------------
# in-memory double


def _matches(key_expr: str, key: str) -> bool:
    return zenoh.KeyExpr(key_expr).intersects(key)


class _MemoryHandle:
    def __init__(self, on_undeclare: Callable[[], None]) -> None:
        self._on_undeclare = on_undeclare
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._on_undeclare()


class MemoryBus:
    """An in-process 'network': subscriptions, tokens and queryables of all attached transports.

    One delivery thread runs every callback in publication order, as zenoh's
    network threads would; :meth:`flush` waits until everything sent so far has
    been delivered.
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: dict[int, tuple[str, DataCallback]] = {}
        self._alive_subs: dict[int, tuple[str, AliveCallback]] = {}
        self._tokens: dict[int, str] = {}
        self._queryables: dict[int, tuple[str, QueryHandler]] = {}
        self._responders: dict[int, tuple[str, Responder]] = {}
        self._next_id = 0
        self._queue: queue.Queue[tuple[Callable[..., None], tuple[Any, ...]] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._deliver, name="memory-bus", daemon=True)
        self._thread.start()

    def _new_id(self) -> int:
        with self._lock:
            self._next_id += 1
            return self._next_id

    def _deliver(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                fn, args = item
                fn(*args)
            finally:
                self._queue.task_done()

    def flush(self) -> None:
        self._queue.join()

    def stop(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5)

    def publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            targets = [cb for expr, cb in self._subs.values() if _matches(expr, key)]
        for cb in targets:
            self._queue.put((cb, (key, bytes(payload))))

    def subscribe(self, key_expr: str, callback: DataCallback) -> tuple[int, _MemoryHandle]:
        sid = self._new_id()
        with self._lock:
            self._subs[sid] = (key_expr, _guarded(callback, key_expr))
        return sid, _MemoryHandle(lambda: self._drop(self._subs, sid))

    def matching(self, key: str) -> bool:
        with self._lock:
            return any(_matches(expr, key) for expr, _ in self._subs.values())

    def declare_token(self, key: str) -> tuple[int, _MemoryHandle]:
        tid = self._new_id()
        with self._lock:
            self._tokens[tid] = key
            targets = [cb for expr, cb in self._alive_subs.values() if _matches(expr, key)]
        for cb in targets:
            self._queue.put((cb, (key, True)))
        return tid, _MemoryHandle(lambda: self._drop_token(tid))

    def _drop_token(self, tid: int) -> None:
        with self._lock:
            key = self._tokens.pop(tid, None)
            if key is None:
                return
            still = key in self._tokens.values()
            targets = [cb for expr, cb in self._alive_subs.values() if _matches(expr, key)]
        if not still:
            for cb in targets:
                self._queue.put((cb, (key, False)))

    def subscribe_liveliness(self, key_expr: str, callback: AliveCallback, history: bool) -> tuple[int, _MemoryHandle]:
        sid = self._new_id()
        run = _guarded(callback, key_expr)
        with self._lock:
            self._alive_subs[sid] = (key_expr, run)
            present = sorted({k for k in self._tokens.values() if _matches(key_expr, k)}) if history else []
        for key in present:
            self._queue.put((run, (key, True)))
        return sid, _MemoryHandle(lambda: self._drop(self._alive_subs, sid))

    def queryable(self, key: str, handler: QueryHandler) -> tuple[int, _MemoryHandle]:
        qid = self._new_id()
        with self._lock:
            self._queryables[qid] = (key, handler)
        return qid, _MemoryHandle(lambda: self._drop(self._queryables, qid))

    def responder(self, key: str, handler: Responder) -> tuple[int, _MemoryHandle]:
        qid = self._new_id()
        with self._lock:
            self._responders[qid] = (key, handler)
        return qid, _MemoryHandle(lambda: self._drop(self._responders, qid))

    def query(self, key_expr: str, timeout_s: float = 1.0, payload: bytes | None = None) -> list[tuple[str, bytes]]:
        with self._lock:
            targets = [(k, h) for k, h in self._queryables.values() if _matches(key_expr, k)]
            asked = [(k, h) for k, h in self._responders.values() if _matches(key_expr, k)]
        out = self._ask(key_expr, asked, payload or b"", timeout_s)
        for key, handler in targets:
            try:
                payload = handler(key_expr)
            except Exception:
                log.exception("queryable %s failed", key)
                continue
            if payload is not None:
                out.append((key, payload))
        return out

    @staticmethod
    def _ask(key_expr: str, asked: list[tuple[str, Responder]], payload: bytes,
             timeout_s: float) -> list[tuple[str, bytes]]:
        """Ask every matching responder; wait up to ``timeout_s`` for each one's (possibly later) reply."""
        out: list[tuple[str, bytes]] = []
        for key, handler in asked:
            answered: queue.Queue[bytes] = queue.Queue(maxsize=1)

            def reply(data: bytes, box: queue.Queue[bytes] = answered) -> None:
                try:
                    box.put_nowait(bytes(data))
                except queue.Full:
                    pass

            try:
                handler(key_expr, payload, reply)
                out.append((key, answered.get(timeout=timeout_s)))
            except queue.Empty:
                continue
            except Exception:
                log.exception("responder %s failed", key)
        return out

    def _drop(self, table: dict[int, Any], ident: int) -> None:
        with self._lock:
            table.pop(ident, None)


class MemoryTransport:
    """:class:`Transport` attached to a :class:`MemoryBus`; closing it drops its tokens."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus = bus
        self._handles: list[_MemoryHandle] = []
        self.closed = False

    def __enter__(self) -> MemoryTransport:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _keep(self, pair: tuple[int, _MemoryHandle]) -> _MemoryHandle:
        self._handles.append(pair[1])
        return pair[1]

    def _check_open(self) -> None:
        if self.closed:
            raise MtlplanError("transport is closed")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        self.bus.publish(key, payload)

    def subscribe(self, key_expr: str, callback: DataCallback) -> Handle:
        self._check_open()
        return self._keep(self.bus.subscribe(key_expr, callback))

    def declare_token(self, key: str) -> Handle:
        self._check_open()
        return self._keep(self.bus.declare_token(key))

    def subscribe_liveliness(self, key_expr: str, callback: AliveCallback, history: bool = True) -> Handle:
        self._check_open()
        return self._keep(self.bus.subscribe_liveliness(key_expr, callback, history))

    def queryable(self, key: str, handler: QueryHandler) -> Handle:
        self._check_open()
        return self._keep(self.bus.queryable(key, handler))

    def responder(self, key: str, handler: Responder) -> Handle:
        self._check_open()
        return self._keep(self.bus.responder(key, handler))

    def query(self, key_expr: str, timeout_s: float = 1.0,
              payload: bytes | None = None) -> list[tuple[str, bytes]]:
        self._check_open()
        return self.bus.query(key_expr, timeout_s, payload)

    def wait_matching(self, key: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.bus.matching(key):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles.clear()
