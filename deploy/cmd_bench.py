"""``mtlplan bench NAME``: the benchmarks, one module ``deploy/bench_<NAME>.py`` each.

A benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``;
its docstring is the help text (as plain text: see :func:`plain_text`), its first line the one-line
help. Registering one is one line in :data:`BENCHES`.
"""
from __future__ import annotations

import argparse
import importlib
import re

BENCHES = (
    "single",
    "runtime",
    "group",
    "faults",
    "scale",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print its table",
                                   description="Benchmarks: " + ", ".join(BENCHES) + ".")
    benches = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name in BENCHES:
        module = importlib.import_module(f"deploy.bench_{name}")
        doc = plain_text((module.__doc__ or name).strip())
        first = re.sub(r"^mtlplan bench \w+: ", "", doc.splitlines()[0])
        sub = benches.add_parser(name, help=first[:1].upper() + first[1:], description=doc)
        module.add_arguments(sub)
        sub.set_defaults(func=module.run)


def plain_text(doc: str) -> str:
    """A docstring as ``--help`` text: reStructuredText roles and literals as the plain words, and the
    design note's sections as the project's docs."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    text = re.sub(r"\*(\w[^*]*)\*", r"\1", text)
    return re.sub(r"DESIGN\.md §\d+", "docs/planning.md", text)
