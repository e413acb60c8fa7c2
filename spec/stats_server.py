"""The transport side of process health: a process answers stats queries with its :class:`ProcessStats`.

The message types live in :mod:`spec.health` (pure data, no transport); this
module is what a process shell (agent, hub, env) runs over its
:class:`spec.transport.Transport`.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Mapping

from spec.health import PEAK_RSS_COUNTER, ProcessStats, peak_rss_kib
from spec.keys import Keys
from spec.transport import Transport
from spec.wire import encode


class StatsServer:
    """Answers ``stats/<role>/<id>`` with the current counts; :meth:`publish_final` sends them once at the end.

    ``dropped`` and ``counters`` are read when asked (plain integer reads: safe
    from the transport's threads).
    """

    def __init__(self, transport: Transport, keys: Keys, role: str, ident: str, dropped: Callable[[], int],
                 counters: Callable[[], Mapping[str, int]] | None = None) -> None:
        self.transport = transport
        self.key = keys.stats(role, ident)
        self.role, self.ident = role, ident
        self._dropped = dropped
        self._counters = counters or dict
        transport.queryable(self.key, lambda _key: encode(self.stats()))

    def stats(self, final: bool = False) -> ProcessStats:
        """The counts now; ``counters["peak_rss_kib"]`` is the process's own peak RSS (see :func:`peak_rss_kib`)."""
        counters = dict(self._counters())
        peak = peak_rss_kib()
        if peak is not None:
            counters[PEAK_RSS_COUNTER] = peak
        return ProcessStats(self.role, self.ident, os.getpid(), int(self._dropped()), counters, final)

    def publish_final(self) -> None:
        self.transport.publish(self.key, encode(self.stats(final=True)))
