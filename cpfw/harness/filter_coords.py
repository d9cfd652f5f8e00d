"""What a filter label stands for, as non-dimension coordinates along ``filter``.

A results Dataset indexes filters by the spec's labels ("PF", "CPF"). These coordinates say what
each label is, so results can be selected and grouped by it (docs/architecture.md#results)::

    res.where(res.constraint == "barrier", drop=True)     # the constrained filters
    res["nmse"].groupby("plugin").mean()                  # per filter plugin
    res.sel(filter=res.N == 100)

- ``plugin``: the filter plugin name (``bootstrap``, ``auxiliary``, ``etkf``, ...);
- ``constraint``: the constraint as its outputs name it (``"barrier"`` for the CPF,
  ``"barrier_proposal"`` for the guided barrier, ``as_proposal = true``), or ``"none"``;
- ``N``: particles or members (the factory's default when the spec does not give it); left out
  when ``N`` is itself a sweep dim (then the dim says it);
- ``kernel``: the SDE scheme: the filter's ``kernel``, else the model's ``scheme`` (its default
  when not given; for a model plugin without a ``scheme`` parameter the class attribute
  ``scheme`` of its factory, else ``"model default"``: never the string ``"None"``).

A parameter that is swept for one filter but not for another is shown as ``"swept"``.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

__all__ = ["filter_coords"]

_LONG = {
    "plugin": "filter plugin of the label",
    "constraint": 'constraint of the label as its outputs name it ("none": unconstrained)',
    "N": "number of particles or ensemble members",
    "kernel": "SDE scheme (kernel K^h) the filter moves with",
}


def _default(kind: str, name: str, param: str) -> Any:
    from ..registry import get_registry

    try:
        factory = get_registry().get(kind, name).factory
        p = inspect.signature(factory).parameters.get(param)
    except Exception:  # unknown plugin or no signature: the default is not known
        return None
    if p is None or p.default is inspect.Parameter.empty:
        return None
    return p.default


def _class_scheme(name: str) -> str:
    """The ``scheme`` class attribute of model plugin ``name``'s factory, or "model default"."""
    from ..registry import get_registry

    try:
        scheme = getattr(get_registry().get("models", name).factory, "scheme", None)
    except Exception:  # unknown plugin: the scheme is not known
        scheme = None
    return scheme if isinstance(scheme, str) and scheme else "model default"


def _constraint_name(cfg: dict) -> str:
    """The name the label's constraint records in outputs (``barrier_proposal`` for the guided
    barrier), else the plugin name (e.g. when a parameter is swept and the build is refused)."""
    name = cfg.get("constraint")
    if not name:
        return "none"
    from ..registry import get_registry

    try:
        built = get_registry().make("constraints", name, **(cfg.get("constraint_params") or {}))
        return str(getattr(built, "name", name))
    except Exception:  # swept or invalid parameters: the spec validation reports those
        return str(name)


def filter_coords(spec: Any) -> dict[str, tuple[str, np.ndarray, dict]]:
    """``{name: ("filter", values, attrs)}`` for :meth:`xarray.Dataset.assign_coords`."""
    labels = list(spec.filters)
    dims = set(spec.dims)
    plugin, constraint, n, kernel = [], [], [], []
    model_scheme = spec.model.get("scheme")
    if model_scheme is None:
        model_scheme = _default("models", spec.model["name"], "scheme")
    if not isinstance(model_scheme, str):
        model_scheme = _class_scheme(spec.model["name"])
    for label in labels:
        cfg = spec.filters[label]
        plugin.append(str(cfg["filter"]))
        constraint.append(_constraint_name(cfg))
        value = cfg.get("N", _default("filters", cfg["filter"], "N"))
        n.append(-1 if value is None or isinstance(value, list) else int(value))
        k = cfg.get("kernel") or model_scheme
        kernel.append("swept" if isinstance(k, list) else str(k))
    out: dict[str, tuple[str, np.ndarray, dict]] = {
        "plugin": ("filter", np.asarray(plugin, dtype=object), {}),
        "constraint": ("filter", np.asarray(constraint, dtype=object), {}),
        "kernel": ("filter", np.asarray(kernel, dtype=object), {}),
    }
    if "N" not in dims:
        out["N"] = ("filter", np.asarray(n, dtype=np.int64), {"comment": "-1: not known"})
    for name, (dim, values, attrs) in list(out.items()):
        if name in dims:  # a sweep dim of that name already says it
            del out[name]
            continue
        out[name] = (dim, values, {"long_name": _LONG[name], **attrs})
    return out
