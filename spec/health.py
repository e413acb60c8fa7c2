"""Process health on the wire: dropped-message counts and the hub's membership events.

Every long-running process (env, hub, agent, the launcher's recorder) drops a
message that is malformed or does not fit the run -- not msgpack, another
protocol version, wrong types or shapes, absurd sizes, NaN/inf, an unknown
agent or run -- with one log line, and counts it.  The counts travel as
:class:`ProcessStats` on ``stats/<role>/<id>``: a
:class:`spec.stats_server.StatsServer` (the transport side, kept out of this
module of message types) answers queries there while the process lives and
publishes the final counts once when it ends, so a run record can show
``dropped_messages`` per process (a process killed with SIGKILL keeps the
count last queried).

:class:`HubEvent` is the hub's account of a membership decision on
``hub/event``: the team it coordinates changed (``team_changed``), a group
task can no longer be met with the agents alive (``task_unsatisfiable``) or
can again (``task_restored``), a restarted hub took over from the plans it
recovered (``resumed``).

:class:`DropSummary` keeps a flood of bad payloads from flooding the console:
the per-message "dropped ..." log lines become one summary line per second
(per process) with the counts by reason.
"""
from __future__ import annotations

import functools
import logging
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

from spec.errors import WireError
from spec.fields import as_int, as_list, as_str, get
from spec.kinds import HUB_EVENT_KINDS, HubEventKind


@dataclass(frozen=True)
class ProcessStats:
    """``dropped`` messages of one process so far, plus named counters (``{"controls_missed": 3}``)."""

    role: str
    ident: str
    pid: int
    dropped: int
    counters: Mapping[str, int] = field(default_factory=dict)
    final: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {"role": self.role, "ident": self.ident, "pid": self.pid, "dropped": self.dropped,
                "counters": dict(self.counters), "final": self.final}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ProcessStats:
        w = "ProcessStats"
        counters = get(d, "counters", w)
        if not isinstance(counters, Mapping) or len(counters) > 64:
            raise WireError(f"{w}.counters: expected a map of at most 64 counters")
        final = get(d, "final", w)
        if not isinstance(final, bool):
            raise WireError(f"{w}.final: expected true/false")
        return cls(
            role=as_str(get(d, "role", w), f"{w}.role"),
            ident=as_str(get(d, "ident", w), f"{w}.ident"),
            pid=as_int(get(d, "pid", w), f"{w}.pid", 0, 2**31),
            dropped=as_int(get(d, "dropped", w), f"{w}.dropped", 0),
            counters={as_str(k, f"{w}.counters key"): as_int(v, f"{w}.counters[{k}]", 0)
                      for k, v in counters.items()},
            final=final,
        )


@dataclass(frozen=True)
class HubEvent:
    """A membership decision of the hub at ``step``: ``kind`` in :data:`HUB_EVENT_KINDS`, the ``agents``
    concerned (the lost or re-joined ones; the new team for ``team_changed``) and a sentence."""

    step: int
    kind: HubEventKind
    agents: tuple[str, ...]
    detail: str = ""

    def __post_init__(self) -> None:
        if self.kind not in HUB_EVENT_KINDS:
            raise WireError(f"HubEvent.kind: {self.kind!r} is not one of {', '.join(HUB_EVENT_KINDS)}")

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "kind": self.kind, "agents": list(self.agents), "detail": self.detail}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> HubEvent:
        w = "HubEvent"
        return cls(
            step=as_int(get(d, "step", w), f"{w}.step", 0),
            kind=cast(HubEventKind, as_str(get(d, "kind", w), f"{w}.kind")),  # checked in __post_init__
            agents=tuple(as_str(a, f"{w}.agents") for a in as_list(get(d, "agents", w), f"{w}.agents")),
            detail=as_str(get(d, "detail", w), f"{w}.detail"),
        )


def peak_rss_kib(pid: int | str = "self") -> int | None:
    """A process's own peak resident set in KiB (``VmHWM`` of ``/proc/PID/status``), None where unknown.

    Not ``getrusage``: Linux starts a process's ``ru_maxrss`` at its parent's RSS at the fork before exec.
    """
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


#: the counter in every :class:`ProcessStats` that carries the process's peak RSS (KiB)
PEAK_RSS_COUNTER = "peak_rss_kib"


#: one summary line per this many seconds at most
DROP_SUMMARY_S = 1.0
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


@functools.lru_cache(maxsize=1024)
def drop_reason(text: str) -> str:
    """A drop's reason without its numbers, so that drops of one kind count together."""
    return _NUMBER.sub("N", text)[:100]


class DropSummary(logging.Filter):
    """A logging filter: "dropped ..." records are counted by reason; at most one passes per
    ``period_s``, rewritten as the summary of everything dropped since the last one.  :meth:`flush`
    logs what is left (call it when the process ends)."""

    def __init__(self, period_s: float = DROP_SUMMARY_S, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.period_s = period_s
        self.clock = clock
        self.counts: Counter[str] = Counter()
        self._last: float | None = None
        self._since: float | None = None
        self._lock = threading.Lock()
        self._target: logging.Logger | None = None

    @staticmethod
    def is_drop(record: logging.LogRecord) -> bool:
        return isinstance(record.msg, str) and "dropped" in record.msg and not getattr(record, "drop_summary", False)

    def filter(self, record: logging.LogRecord) -> bool:
        if not self.is_drop(record):
            return True
        args = record.args
        line = self.count(drop_reason(str(args[-1]) if isinstance(args, tuple) and args else record.getMessage()))
        if line is None:
            return False
        record.msg, record.args = line, ()
        self._target = self._target or logging.getLogger(record.name)
        return True

    def count(self, reason: str) -> str | None:
        """Count one drop; the summary line when one is due (else None)."""
        with self._lock:
            now = self.clock()
            self.counts[reason] += 1
            self._since = now if self._since is None else self._since
            if self._last is not None and now - self._last < self.period_s:
                return None
            self._last = now
            return self._summary(now)

    def _summary(self, now: float) -> str:
        total = sum(self.counts.values())
        parts = "; ".join(f"{count} x {reason}" for reason, count in self.counts.most_common(5))
        more = len(self.counts) - 5
        span = now - (self._since if self._since is not None else now)
        self.counts.clear()
        self._since = None
        return (f"dropped {total} message{'s' if total != 1 else ''} in {span:.1f} s: {parts}"
                + (f"; {more} other reasons" if more > 0 else ""))

    def flush(self, logger: logging.Logger | None = None) -> None:
        """Log the counts not summarised yet (one line), on ``logger`` or the one drops came from."""
        with self._lock:
            if not self.counts:
                return
            line = self._summary(self.clock())
            self._last = self.clock()
        (logger or self._target or logging.getLogger("mtlplan")).warning(line, extra={"drop_summary": True})


#: the summaries :func:`summarise_drops` attached, newest last (:func:`log_drop` counts into the newest)
_ACTIVE: list[DropSummary] = []


def log_drop(logger: logging.Logger, message: str, *args: object) -> None:
    """``logger.warning(message, *args)`` for a dropped message (``args[-1]`` the reason), made cheap.

    While a :func:`summarise_drops` summary is active the drop is only counted, and a log record is
    made only when a summary line is due: a hostile burst costs no record (stack walk, formatting,
    handler locks) per payload.
    """
    if not _ACTIVE or not logger.isEnabledFor(logging.WARNING):
        logger.warning(message, *args)
        return
    summary = _ACTIVE[-1]
    line = summary.count(drop_reason(str(args[-1]) if args else message))
    if line is not None:
        summary._target = summary._target or logger
        logger.warning(line, extra={"drop_summary": True})


def summarise_drops(handlers: list[logging.Handler] | None = None) -> DropSummary:
    """Attach one :class:`DropSummary` to ``handlers`` (default: the root logger's, made if there are none)."""
    if handlers is None:
        root = logging.getLogger()
        if not root.handlers:
            logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
        handlers = root.handlers
    summary = DropSummary()
    for handler in handlers:
        handler.addFilter(summary)
    _ACTIVE.append(summary)
    return summary
