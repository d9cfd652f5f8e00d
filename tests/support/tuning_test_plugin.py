"""A filter whose NMSE is a known function of its parameters (the tuning tests' known optimum).

``known_optimum`` returns the mean (1 + sqrt(f)) y_n with

    f(a, b, c, n) = (a - 2)^2 + (log10 b - 1)^2 + 0.25 [c != "on"] + (n - 4)^2 / 100,

so on a model observing every component exactly (H = I, R -> 0, y_n = X_n) its NMSE is f, with
the minimum 0 at a = 2, b = 10, c = "on", n = 4. ``delay`` (s) makes a trial slow enough to be
killed in the middle; with ``fail_above``, a filter whose ``a`` is above it raises in
``batch_filter`` (a failed cell).
"""

import math
import time

import numpy as np
import xarray as xr

import cpfw
from cpfw.filtering import observations_array
from cpfw.protocols import PluginSpec

OPTIMUM = {"a": 2.0, "b": 10.0, "c": "on", "n": 4}


def f(a: float, b: float, c: str, n: int) -> float:
    return (a - 2.0) ** 2 + (math.log10(b) - 1.0) ** 2 + 0.25 * (c != "on") + (n - 4) ** 2 / 100


class KnownOptimum:
    name = "known_optimum"

    def __init__(self, model, *, a=0.0, b=1.0, c="off", n=0, delay=0.0, fail_above=None, rng=None):
        self.model, self.delay = model, float(delay)
        self.fails = fail_above is not None and a > fail_above
        self.factor = 1.0 + math.sqrt(f(float(a), float(b), str(c), int(n)))

    def batch_filter(self, zs):
        if self.delay:
            time.sleep(self.delay)
        if self.fails:
            raise RuntimeError("known_optimum: a is above fail_above")
        z = observations_array(self.model, zs)
        mean = self.factor * z
        times = self.model.times[1:]
        return xr.Dataset(
            {"mean": (("time", "state"), mean), "var": (("time", "state"), np.zeros_like(mean))},
            coords={"time": times, "state": np.arange(mean.shape[1])},
        )


@cpfw.hookimpl
def cpfw_filters():
    return [PluginSpec("known_optimum", KnownOptimum, "NMSE = f(a, b, c, n) exactly (tests)")]
