"""Is the best trial better than the baseline, or only luckier? Paired differences over runs.

Every trial of a tuning filters the same data with the same random numbers (common random
numbers, docs/architecture.md#shapes-and-seeding), so two trials are compared run by run: with
o_a(r), o_b(r) the objective of run r in trials a and b, the difference of their means is

    D = mean_r d_r,   d_r = o_a(r) - o_b(r),   SE(D) = sd_r(d_r) / sqrt(n)

over the n runs both finished. The paired SE is smaller than either trial's own SE when the runs'
objectives move together (a hard data set is hard for every parameter value), which is what
common random numbers buy. The best trial is *distinguishable* from another when
``abs(D) >= Z_DISTINGUISHABLE * SE(D)`` (2: about a 5 % two-sided test for a normal D; with few
runs the t distribution's tails are heavier, so say it as the evidence it is, not a proof).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Z_DISTINGUISHABLE", "PairedDifference", "paired_difference"]

#: ``abs(D) / SE(D)`` from which the best trial counts as distinguishable from another.
Z_DISTINGUISHABLE = 2.0


@dataclass(frozen=True)
class PairedDifference:
    """``mean`` = D of trial a minus trial b, its standard error ``se`` over ``n`` paired runs."""

    mean: float
    se: float
    n: int

    @property
    def z(self) -> float:
        """D / SE(D) (NaN when the SE is 0 or unknown)."""
        return self.mean / self.se if self.se > 0 and math.isfinite(self.se) else math.nan

    @property
    def distinguishable(self) -> bool:
        """``abs(D) >= Z_DISTINGUISHABLE * SE(D)``, or a nonzero D with no spread at all."""
        if self.n < 2 or not math.isfinite(self.mean):
            return False
        if self.se == 0.0:
            return self.mean != 0.0
        return abs(self.mean) >= Z_DISTINGUISHABLE * self.se

    def words(self, objective: str) -> str:
        """``"nmse -0.012 +- 0.004 (paired over 8 runs, 3.0 SE): distinguishable"``."""
        if self.n == 0:
            return "no run finished in both trials"
        se = f" +- {self.se:.2g}" if math.isfinite(self.se) else ""
        z = f", {abs(self.z):.1f} SE" if math.isfinite(self.z) else ""
        verdict = (
            "distinguishable"
            if self.distinguishable
            else f"NOT distinguishable (under {Z_DISTINGUISHABLE:g} SE): within the noise"
        )
        return f"{objective} {self.mean:+.4g}{se} (paired over {self.n} runs{z}): {verdict}"


def paired_difference(a: np.ndarray, b: np.ndarray) -> PairedDifference:
    """D and SE(D) of the per-run objectives ``a`` minus ``b`` (each (n_runs,), NaN: not run)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = int(d.size)
    if n == 0:
        return PairedDifference(math.nan, math.nan, 0)
    se = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return PairedDifference(float(d.mean()), se, n)
