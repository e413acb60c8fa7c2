"""The MTL language: AST, parser, positive normal form, discretisation."""
from spec.mtl.ast import (
    UNBOUNDED,
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Not,
    Or,
    Prop,
    Until,
    children,
    props,
    to_text,
)
from spec.mtl.normal import check_names, compile_spec, discretize, horizon_steps, pnf
from spec.mtl.parser import parse

__all__ = [
    "UNBOUNDED",
    "Always",
    "And",
    "Const",
    "Eventually",
    "Formula",
    "Implies",
    "Interval",
    "Not",
    "Or",
    "Prop",
    "Until",
    "check_names",
    "children",
    "compile_spec",
    "discretize",
    "horizon_steps",
    "parse",
    "pnf",
    "props",
    "to_text",
]
