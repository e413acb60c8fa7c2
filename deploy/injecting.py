"""Ask the environment of a running run for a region change and hear whether it was applied.

:func:`send_inject` is the one client-side call (``mtlplan inject`` uses it,
and so does the browser view, from a thread executor): it sends the
wire-encoded :class:`spec.wire.InjectCommand` as the payload of a zenoh query
on ``env/inject`` and returns the env's :class:`spec.messages.InjectAnswer`.
The env answers a change that does not fit the run at once, and any other
once the control step that applies it has published its regions, so the wait
is at most about one step.
"""
from __future__ import annotations

import zenoh

from spec.errors import MtlplanError, WireError
from spec.keys import Keys
from spec.messages import InjectAnswer
from spec.transport import Transport
from spec.wire import InjectCommand, decode, encode

DEFAULT_TIMEOUT_S = 10.0


def send_inject(transport_or_session: Transport | zenoh.Session, keys: Keys, command: InjectCommand,
                timeout_s: float = DEFAULT_TIMEOUT_S) -> InjectAnswer:
    """The env's answer to ``command``; :class:`MtlplanError` if no env of run ``keys.run`` answers in time."""
    payload = encode(command)
    if isinstance(transport_or_session, zenoh.Session):
        replies = [(str(r.ok.key_expr), r.ok.payload.to_bytes())
                   for r in transport_or_session.get(keys.inject, payload=payload, timeout=timeout_s)
                   if r.ok is not None]
    elif hasattr(transport_or_session, "query"):
        replies = transport_or_session.query(keys.inject, timeout_s, payload)
    else:
        raise TypeError(f"send_inject needs a Transport or a zenoh.Session, got {type(transport_or_session).__name__}")
    if not replies:
        raise MtlplanError(f"inject: no environment of run {keys.run!r} answered within {timeout_s:g} s "
                           "(has the run ended?)")
    try:
        return decode(replies[0][1], InjectAnswer)
    except WireError as err:
        raise MtlplanError(f"inject: the environment's answer is malformed: {err}") from None


def live_changes(cause: str) -> list[tuple[str, str, str]]:
    """The live (not scripted) changes named in a regions update's cause, ``"SOURCE KIND REGION"``
    parts joined by ``"; "`` (e.g. ``"view move wp1; scripted add block"``): (source, kind, region)."""
    out = []
    for part in cause.split("; "):
        words = part.split(" ", 2)
        if len(words) == 3 and words[0] != "scripted":
            out.append((words[0], words[1], words[2]))
    return out
