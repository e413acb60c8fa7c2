"""``mtlplan bench NAME``: the benchmarks, one module ``deploy/bench_<NAME>.py`` each.

A benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``;
its docstring's first line is the help text. Registering one is one line in
:data:`BENCHES`.
"""
from __future__ import annotations

import argparse
import importlib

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
        doc = (module.__doc__ or name).strip()
        sub = benches.add_parser(name, help=doc.splitlines()[0], description=doc)
        module.add_arguments(sub)
        sub.set_defaults(func=module.run)
