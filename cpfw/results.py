"""CF-style attributes and JSON configuration for result Datasets (docs/architecture.md#results)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from ._version import __version__

__all__ = ["cf_attrs", "to_jsonable", "config_json"]


def to_jsonable(obj: Any) -> Any:
    """Turn numpy scalars and arrays (and nested containers of them) into JSON-ready values."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.random.Generator | np.random.SeedSequence):
        return repr(obj)
    if isinstance(obj, int | float | str | bool) or obj is None:
        return obj
    name = getattr(obj, "name", None)
    return name if isinstance(name, str) else repr(obj)


def config_json(config: dict[str, Any]) -> str:
    """The configuration as a canonical JSON string (sorted keys), for a ``config`` attribute."""
    return json.dumps(to_jsonable(config), sort_keys=True)


def cf_attrs(title: str, history: str, config: dict[str, Any] | None = None) -> dict[str, str]:
    """Global attributes: Conventions, title, source = "cpfw <version>", history, config."""
    attrs = {
        "Conventions": "CF-1.8",
        "title": title,
        "source": f"cpfw {__version__}",
        "history": history,
    }
    if config is not None:
        attrs["config"] = config_json(config)
    return attrs
