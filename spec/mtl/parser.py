"""Recursive-descent parser for the MTL concrete syntax.

Grammar (intervals in seconds)::

    formula  := implies
    implies  := or ( '->' implies )?
    or       := and ( ('|' | 'or' | '∨') and )*
    and      := until ( ('&' | 'and' | '∧') until )*
    until    := unary ( 'U' interval? unary )?
    unary    := ('!' | 'not' | '¬') unary
              | ('G' | 'always' | '□') interval? unary
              | ('F' | 'eventually' | '◇') interval? unary
              | '(' formula ')' | 'true' | 'false'
              | NAME ( '@' AGENT )?
    interval := '[' NUMBER ',' NUMBER ']'
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from spec.errors import FormulaSyntaxError
from spec.mtl.ast import UNBOUNDED, Always, And, Const, Eventually, Formula, Implies, Interval, Not, Or, Prop, Until

_KEYWORDS = {
    "!": "NOT", "not": "NOT", "¬": "NOT",
    "G": "ALWAYS", "always": "ALWAYS", "□": "ALWAYS",
    "F": "EVENTUALLY", "eventually": "EVENTUALLY", "◇": "EVENTUALLY",
    "U": "UNTIL", "|": "OR", "or": "OR", "∨": "OR", "&": "AND", "and": "AND", "∧": "AND",
    "->": "IMPLIES", "true": "TRUE", "false": "FALSE",
    "(": "(", ")": ")", "[": "[", "]": "]", ",": ",", "@": "@",
}
_TOKEN = re.compile(
    r"(?P<ws>\s+)|(?P<number>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op>->|[!¬□◇|∨&∧()\[\],@])"
)
_DESCRIBE = {
    "NOT": "'!'", "ALWAYS": "'G'", "EVENTUALLY": "'F'", "UNTIL": "'U'", "OR": "'|'", "AND": "'&'",
    "IMPLIES": "'->'", "TRUE": "'true'", "FALSE": "'false'", "NAME": "a name", "NUMBER": "a number",
    "END": "the end of the formula",
}


@dataclass(frozen=True)
class _Token:
    kind: str
    text: str
    start: int


def _tokenize(text: str, source: str) -> list[_Token]:
    tokens: list[_Token] = []
    pos = 0
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            raise FormulaSyntaxError(f"unexpected character {text[pos]!r}", text, pos, source)
        group, value = match.lastgroup, match.group()
        if group == "number":
            tokens.append(_Token("NUMBER", value, pos))
        elif group == "name":
            tokens.append(_Token(_KEYWORDS.get(value, "NAME"), value, pos))
        elif group == "op":
            tokens.append(_Token(_KEYWORDS[value], value, pos))
        pos = match.end()
    tokens.append(_Token("END", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str, source: str) -> None:
        self.text, self.source = text, source
        self.tokens = _tokenize(text, source)
        self.pos = 0

    @property
    def tok(self) -> _Token:
        return self.tokens[self.pos]

    def fail(self, message: str, token: _Token | None = None) -> FormulaSyntaxError:
        token = token or self.tok
        found = _DESCRIBE.get(token.kind, repr(token.text)) if token.kind in ("END",) else repr(token.text)
        return FormulaSyntaxError(f"{message}, found {found}", self.text, token.start, self.source)

    def take(self, kind: str, what: str) -> _Token:
        if self.tok.kind != kind:
            raise self.fail(f"expected {what}")
        token = self.tok
        self.pos += 1
        return token

    def accept(self, kind: str) -> _Token | None:
        if self.tok.kind == kind:
            token = self.tok
            self.pos += 1
            return token
        return None

    def parse(self) -> Formula:
        if self.tok.kind == "END":
            raise FormulaSyntaxError("empty formula", self.text, 0, self.source)
        node = self.implies()
        if self.tok.kind != "END":
            raise self.fail("expected an operator ('&', '|', '->', 'U') or the end of the formula")
        return node

    def implies(self) -> Formula:
        start = self.tok.start
        lhs = self.disjunction()
        if self.accept("IMPLIES"):
            rhs = self.implies()
            return Implies(lhs, rhs, span=(start, self.tok.start))
        return lhs

    def disjunction(self) -> Formula:
        start = self.tok.start
        args = [self.conjunction()]
        while self.accept("OR"):
            args.append(self.conjunction())
        return args[0] if len(args) == 1 else Or(tuple(args), span=(start, self.tok.start))

    def conjunction(self) -> Formula:
        start = self.tok.start
        args = [self.until()]
        while self.accept("AND"):
            args.append(self.until())
        return args[0] if len(args) == 1 else And(tuple(args), span=(start, self.tok.start))

    def until(self) -> Formula:
        start = self.tok.start
        lhs = self.unary()
        if self.accept("UNTIL"):
            interval = self.interval()
            rhs = self.unary()
            return Until(lhs, rhs, interval, span=(start, self.tok.start))
        return lhs

    def unary(self) -> Formula:
        token = self.tok
        kind = token.kind
        if kind == "NOT":
            self.pos += 1
            return Not(self.unary(), span=(token.start, self.tok.start))
        if kind in ("ALWAYS", "EVENTUALLY"):
            self.pos += 1
            interval = self.interval()
            arg = self.unary()
            node = Always if kind == "ALWAYS" else Eventually
            return node(arg, interval, span=(token.start, self.tok.start))
        if kind == "(":
            self.pos += 1
            inner = self.implies()
            if self.tok.kind != ")":
                raise self.fail(f"expected ')' to close the '(' at column {token.start + 1}")
            self.pos += 1
            return inner
        if kind in ("TRUE", "FALSE"):
            self.pos += 1
            return Const(kind == "TRUE", span=(token.start, self.tok.start))
        if kind == "NAME":
            self.pos += 1
            agent = None
            if self.accept("@"):
                if self.tok.kind not in ("NAME", "NUMBER"):
                    raise self.fail("expected an agent id after '@'")
                agent_token = self.tok
                if agent_token.kind == "NUMBER" and not agent_token.text.isdigit():
                    raise self.fail("an agent id is a name or a whole number")
                agent = agent_token.text
                self.pos += 1
            return Prop(token.text, agent, span=(token.start, self.tok.start))
        raise self.fail("expected a proposition, 'true', 'false', '(', '!', 'G', 'F'")

    def interval(self) -> Interval:
        opening = self.accept("[")
        if opening is None:
            return UNBOUNDED
        lo_token = self.take("NUMBER", "the interval's lower bound (seconds)")
        self.take(",", "',' between the interval's bounds")
        hi_token = self.take("NUMBER", "the interval's upper bound (seconds)")
        self.take("]", "']' to close the interval")
        lo, hi = float(lo_token.text), float(hi_token.text)
        if hi < lo:
            raise FormulaSyntaxError(
                f"interval [{lo_token.text},{hi_token.text}] is empty: its upper bound is below its lower bound",
                self.text, opening.start, self.source,
            )
        return Interval(lo, hi)


def parse(text: str, source: str = "<formula>") -> Formula:
    """Parse ``text`` into an AST; raise :class:`FormulaSyntaxError` with line, column and caret."""
    if not isinstance(text, str):
        raise FormulaSyntaxError(f"a formula must be text, not {type(text).__name__}", "", 0, source)
    return _Parser(text, source).parse()
