"""One error hierarchy for the whole of mtlplan.

Every error a user can cause (a bad formula, a bad scenario, a bad message,
an infeasible task) is a :class:`MtlplanError`; the CLI prints ``str(err)``
and exits 2, never a traceback.
"""
from __future__ import annotations

import difflib
from collections.abc import Iterable


class MtlplanError(Exception):
    """Base class of every error mtlplan reports to a user."""


class FormulaSyntaxError(MtlplanError):
    """A formula that does not parse; the message shows line, column and a caret."""

    def __init__(self, message: str, text: str, offset: int, source: str = "<formula>") -> None:
        self.problem = message
        self.text = text
        self.offset = offset
        self.source = source
        line_start = text.rfind("\n", 0, offset) + 1
        line_end = text.find("\n", offset)
        if line_end < 0:
            line_end = len(text)
        self.line = text.count("\n", 0, offset) + 1
        self.column = offset - line_start + 1
        snippet = text[line_start:line_end]
        caret = " " * (offset - line_start) + "^"
        super().__init__(
            f"{source}:{self.line}:{self.column}: {message}\n  {snippet}\n  {caret}"
        )


class FormulaError(MtlplanError):
    """A formula that parses but means nothing (bad interval, no PNF form, ...)."""


class UnknownNameError(MtlplanError):
    """A region or agent name that is not defined; suggests the closest known one."""

    def __init__(self, kind: str, name: str, known: Iterable[str], where: str = "") -> None:
        known = sorted(known)
        self.kind, self.name, self.known = kind, name, known
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.0) if known else []
        hint = f"; did you mean {close[0]!r}?" if close else "; none are defined"
        place = f"{where}: " if where else ""
        super().__init__(f"{place}unknown {kind} {name!r}{hint} (known: {', '.join(known) or '-'})")


class GeometryError(MtlplanError):
    """Degenerate geometry: empty or unbounded polytope, non-convex polygon, ..."""


class ScenarioError(MtlplanError):
    """A scenario file that fails validation; names the file, the key and the problem."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source, self.key, self.problem = source, key, problem
        super().__init__(f"{source}: {key}: {problem}" if key else f"{source}: {problem}")


class UsageError(MtlplanError):
    """A bad planner option or argument of an mtlplan function (a file's problems are :class:`ScenarioError`);
    names where, the option or argument, and the problem."""

    def __init__(self, where: str, name: str, problem: str) -> None:
        self.where, self.name, self.problem = where, name, problem
        super().__init__(f"{where}: {name}: {problem}" if name else f"{where}: {problem}")


class WireError(MtlplanError):
    """A message from the network that is not what the protocol says."""
