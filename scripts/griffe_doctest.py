"""A griffe extension for the docs build: doctest examples in docstrings become code blocks.

The package's docstrings hold ``>>>`` examples outside a Google ``Examples:`` section; read as
Markdown, their output lines (``[0.0775, 0.0629]``) would be taken for reference links. This
wraps every run of ``>>>``/``...`` lines and the output lines after them in a ``pycon`` fence.
Loaded by mkdocs.yml (mkdocstrings' python handler, ``extensions``); the package is unchanged.
"""

from __future__ import annotations

import griffe


def fence_doctests(text: str) -> str:
    """The docstring ``text`` with each doctest block fenced as ```pycon```."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.lstrip()
        if not stripped.startswith(">>>"):
            out.append(line)
            i += 1
            continue
        indent = line[: len(line) - len(stripped)]
        block = []
        while i < len(lines) and lines[i].strip() and lines[i].startswith(indent):
            block.append(lines[i][len(indent) :])
            i += 1
        out += [f"{indent}```pycon", *(indent + b for b in block), f"{indent}```"]
    return "\n".join(out)


class DoctestFences(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None and ">>>" in obj.docstring.value:
            obj.docstring.value = fence_doctests(obj.docstring.value)
