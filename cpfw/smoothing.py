"""The smoother base class: run a fresh filter forward, a backward pass, one results Dataset.

A smoother plugin (hook ``cpfw_smoothers``, factory ``(filter, **params) -> Smoother``; built by
:func:`cpfw.make_smoother`) subclasses :class:`SmootherBase` and implements :meth:`_check` (refuse
a filter it cannot smooth, before any work), :meth:`_prepare` (e.g. ask a particle filter to keep
its history) and :meth:`_backward` (docs/method.md#smoothers). ``smooth(zs)`` returns an
``xarray.Dataset`` over t_1..t_M (the filter's times):

- ``mean``, ``var`` (time, state): the smoothed mean and variance of X(t_n) given y_1..y_M
  (a fixed-lag smoother: given y_1..y_min(n + lag, M));
- ``draws`` (draw, time, state): draws from the smoother (joint paths for ``rts`` and ``ffbs``,
  marginal draws for ``fixed_lag``; the ``draws_are_paths`` attribute says which);
- ``filter_mean``, ``filter_var`` (time, state), ``log_likelihood`` (time) and ``failed``
  (time) from the filter's run, and its summary attributes (``log_likelihood_total``,
  ``estimates_log_likelihood``, ``n_failed``, ...), with ``config`` naming filter and smoother.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from .errors import ParameterError
from .protocols import Filter
from .results import cf_attrs
from .rng import RngLike, as_generator
from .validation import check_int

__all__ = ["SmootherBase"]

_LONG_NAMES = {
    "mean": "smoothed mean",
    "var": "smoothed variance per component",
    "draws": "draws from the smoother",
    "filter_mean": "filter mean",
    "filter_var": "filter variance per component",
    "log_likelihood": "increment of the filter's log marginal likelihood estimate",
    "failed": "the filter step failed (1) or not (0)",
}


class SmootherBase:
    """Shared parts of the smoothers; subclasses implement :meth:`_backward`.

    Parameters
    ----------
    filter : Filter
        A fresh filter (no step taken yet) of the kind the smoother accepts; ``smooth`` runs it.
    n_draws : int
        Number of draws (>= 1) in ``draws``.
    rng : int, SeedSequence or Generator
        The source of the backward pass's draws (the filter has its own).
    """

    name = "smoother"
    #: whether ``draws`` are joint paths over t_1..t_M (else marginal draws per time)
    draws_are_paths = True

    def __init__(self, filter: Filter, *, n_draws: int = 100, rng: RngLike = 0):
        if not callable(getattr(filter, "batch_filter", None)):
            raise ParameterError("filter", f"expected a cpfw filter, got {filter!r}")
        self.n_draws = check_int("n_draws", n_draws, minimum=1)
        self._check(filter)
        if getattr(filter, "n", 0) != 0:
            raise ParameterError(
                "filter", "the filter has already taken steps: a smoother runs a fresh filter"
            )
        self.filter = filter
        self.rng = as_generator(rng)
        self._used = False

    # -- subclass hooks --------------------------------------------------------------------------
    def _check(self, filter: Filter) -> None:
        """Refuse a filter this smoother cannot smooth (a ParameterError naming ``filter``)."""

    def _prepare(self) -> None:
        """Called before the forward run (e.g. to keep a particle filter's history)."""

    def _backward(
        self, out: xr.Dataset
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:  # pragma: no cover
        """(mean (M, d_x), var (M, d_x), draws (n_draws, M, d_x), extra attributes) from the
        filter's results ``out`` and whatever the filter kept."""
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        return {"smoother": self.name, "n_draws": self.n_draws}

    # -- the interface ---------------------------------------------------------------------------
    def smooth(self, zs: Any) -> xr.Dataset:
        """Filter y_1..y_M (``zs`` as for ``batch_filter``), smooth, return the Dataset described
        in :mod:`cpfw.smoothing`. A smoother runs its filter once: make a new one to smooth again."""
        if self._used:
            raise RuntimeError("this smoother has run its filter: make a new filter and smoother")
        self._used = True
        self._prepare()
        out = self.filter.batch_filter(zs)
        mean, var, draws, extra = self._backward(out)
        return self._dataset(out, mean, var, draws, extra)

    def _dataset(self, out, mean, var, draws, extra) -> xr.Dataset:
        model = self.filter.model
        data = {
            "mean": (("time", "state"), mean),
            "var": (("time", "state"), var),
            "draws": (("draw", "time", "state"), draws),
            "filter_mean": (("time", "state"), out["mean"].values),
            "filter_var": (("time", "state"), out["var"].values),
        }
        # the filter's own name: log_evidence_constrained for a constrained filter (issue 19)
        ll_name = out.attrs.get("log_likelihood_name", "log_likelihood")
        data[ll_name] = (("time",), out[ll_name].values)
        if "failed" in out:
            data["failed"] = (("time",), out["failed"].values)
        ds = xr.Dataset(
            data,
            coords={
                "time": out["time"].values,
                "state": np.arange(model.d_x),
                "draw": np.arange(draws.shape[0]),
            },
        )
        filt_cfg = self.filter.config() if callable(getattr(self.filter, "config", None)) else {}
        ds.attrs = cf_attrs(
            f"{self.name} smoother of {getattr(self.filter, 'name', 'a filter')} on {model.name}",
            f"cpfw {self.name}.smooth",
            {
                "smoother": self.config(),
                "filter": filt_cfg,
                "model": {"name": model.name, "params": model.params},
            },
        )
        keys = ("estimates_log_likelihood", "log_likelihood_target", "log_likelihood_name")
        for key in (f"{ll_name}_total", *keys):
            if key in out.attrs:
                ds.attrs[key] = out.attrs[key]
        if "n_failed" in out.attrs:
            ds.attrs["n_failed"] = out.attrs["n_failed"]
        ds.attrs["smoother"] = self.name
        ds.attrs["draws_are_paths"] = int(self.draws_are_paths)
        ds.attrs.update(extra)
        ds["time"].attrs.update(long_name="time", units="model time units")
        for name, long_name in _LONG_NAMES.items():
            if name in ds:
                ds[name].attrs["long_name"] = long_name
        return ds
