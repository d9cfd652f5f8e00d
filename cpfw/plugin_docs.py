"""Each plugin's parameters with their defaults and one line of description (``cpfw plugins --long``).

The line comes from the factory's numpydoc ``Parameters`` section (``name : type`` followed by an
indented description; the first sentence of it), else from the parameter's annotation in the
signature. Positional-only inputs such as ``model`` are left out: they are not options.
"""

from __future__ import annotations

import inspect
import re
from dataclasses import dataclass
from typing import Any

__all__ = ["ParameterDoc", "describe_parameters", "format_parameters"]

_SKIP = {"model", "self"}


@dataclass(frozen=True)
class ParameterDoc:
    name: str
    default: str  # repr of the default, or "required"
    line: str


def _docstrings(factory: Any) -> list[str]:
    docs = [inspect.getdoc(factory) or ""]
    init = getattr(factory, "__init__", None)
    if inspect.isclass(factory) and init is not None:
        docs.append(inspect.getdoc(init) or "")
        for base in factory.__mro__[1:]:  # shared parameters documented on a base class
            docs.append(inspect.getdoc(base) or "")
    return docs


def _numpydoc_lines(doc: str) -> dict[str, str]:
    """{parameter name: first line of its description} from a numpydoc Parameters section."""
    out: dict[str, str] = {}
    m = re.search(r"^Parameters\n-+\n(.*?)(?:\n\S[^\n]*\n-+\n|\Z)", doc, re.S | re.M)
    if not m:
        return out
    lines = m.group(1).splitlines()
    i = 0
    while i < len(lines):
        head = lines[i]
        if head and not head.startswith(" "):
            names_part, _, typ = head.partition(" : ")
            desc = ""
            j = i + 1
            while j < len(lines) and (lines[j].startswith(" ") or not lines[j].strip()):
                if lines[j].strip() and not desc:
                    desc = lines[j].strip()
                j += 1
            line = desc or typ.strip()
            for name in re.split(r",\s*", names_part.strip()):
                if name.isidentifier():
                    out.setdefault(name, line)
            i = j
        else:
            i += 1
    return out


def describe_parameters(factory: Any) -> list[ParameterDoc]:
    """The keyword parameters of a plugin factory, each with its default and one line."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return []
    described: dict[str, str] = {}
    for doc in _docstrings(factory):
        for k, v in _numpydoc_lines(doc).items():
            described.setdefault(k, v)
    out = []
    for p in sig.parameters.values():
        if p.name in _SKIP or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD, p.POSITIONAL_ONLY):
            continue
        default = "required" if p.default is p.empty else repr(p.default)
        if len(default) > 40:
            default = default[:37] + "..."
        line = described.get(p.name)
        if not line:
            ann = p.annotation
            line = (
                ""
                if ann is p.empty
                else (ann if isinstance(ann, str) else getattr(ann, "__name__", str(ann)))
            )
        out.append(ParameterDoc(p.name, default, line))
    return out


def format_parameters(factory: Any, indent: str = "      ") -> list[str]:
    """Lines ``name = default  description`` for :func:`describe_parameters`."""
    docs = describe_parameters(factory)
    if not docs:
        return [f"{indent}(no parameters)"]
    width = max(len(f"{d.name} = {d.default}") for d in docs)
    return [f"{indent}{f'{d.name} = {d.default}':<{width}}  {d.line}".rstrip() for d in docs]
