"""MJCF as text: a minimal element tree that ``pdmsim.world`` fills and MuJoCo compiles.

``Element(tag, **attrs)``; ``el.add(tag, **attrs)`` appends and returns a child;
``el.child(tag)`` returns the first child of that tag, adding it when absent;
``el.xml()`` is the text. Attribute values: ``bool`` -> ``true``/``false``, integers as
themselves, other numbers by ``repr(float(x))`` (the shortest text that parses back to the
same double, so the compiled model holds exactly the values given), sequences
space-separated, strings escaped. Children are written in the order they were added, which
is the order MuJoCo numbers them in.
"""
from __future__ import annotations

import numbers
from xml.sax.saxutils import quoteattr

import numpy as np


def _value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, str):
        return v
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        return repr(float(v))
    return " ".join(_value(x) for x in v)


class Element:
    """One MJCF element: ``tag``, ``attrs`` (name -> value) and ``children`` in order."""

    __slots__ = ("tag", "attrs", "children")

    def __init__(self, tag: str, **attrs):
        self.tag, self.attrs, self.children = tag, attrs, []

    def add(self, tag: str, **attrs) -> "Element":
        el = Element(tag, **attrs)
        self.children.append(el)
        return el

    def child(self, tag: str) -> "Element":
        for c in self.children:
            if c.tag == tag:
                return c
        return self.add(tag)

    def xml(self) -> str:
        out: list[str] = []
        self._write(out, 0)
        return "\n".join(out) + "\n"

    def _write(self, out: list[str], depth: int) -> None:
        attrs = "".join(f" {k}={quoteattr(_value(v))}" for k, v in self.attrs.items())
        pad = "  " * depth
        if not self.children:
            out.append(f"{pad}<{self.tag}{attrs}/>")
            return
        out.append(f"{pad}<{self.tag}{attrs}>")
        for c in self.children:
            c._write(out, depth + 1)
        out.append(f"{pad}</{self.tag}>")
