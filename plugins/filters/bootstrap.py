"""The bootstrap particle filter, and ``constrained``: the same filter with the barrier constraint.

Propagate through K_n (or K^_n with a constraint), weight by g_n in log space, resample when
ESS / N < ess_threshold (DESIGN.md section 1). The CPF is not a copy of the PF: it is
``make_filter("bootstrap", model, constraint="barrier")``.
"""

from __future__ import annotations

from cpfw import hookimpl
from cpfw.particle import ParticleFilter
from cpfw.protocols import PluginSpec


class BootstrapPF(ParticleFilter):
    """The bootstrap PF; see :class:`cpfw.particle.ParticleFilter` for the parameters."""

    name = "bootstrap"


@hookimpl
def cpfw_filters():
    return [
        PluginSpec(
            "bootstrap",
            BootstrapPF,
            "Bootstrap particle filter (takes constraint= for the constrained PF)",
        ),
    ]
