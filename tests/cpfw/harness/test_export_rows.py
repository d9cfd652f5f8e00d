"""`cpfw export` writes one row per cell, and its failed count is the run's (issue 25, item 1).

Property over sweeps: a filter that does not sweep another filter's dim gives one row per
(run, own point), not one per point of the other filter's dim; the rows' failed sum equals the
failed cells that compare counted.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

import cpfw
from cpfw.harness import last_summary
from cpfw.harness.export import metrics_frame, own_cells


@settings(max_examples=4, deadline=None)
@given(n_runs=st.integers(1, 2), n_p=st.integers(2, 3), n_theta=st.integers(1, 2))
def test_one_row_per_cell(n_runs, n_p, n_theta):
    spec = {
        "seed": 1,
        "n_runs": n_runs,
        "model": {
            "name": "ornstein_uhlenbeck",
            "n_obs": 3,
            "scheme": "euler_maruyama",
            "theta": [0.5, 1.0][:n_theta],
        },
        "filters": {
            "PF": {"filter": "bootstrap", "N": 10},
            # a p this small fails some rejection cells, a large one none
            "CPF": {
                "filter": "bootstrap",
                "N": 10,
                "constraint": "barrier",
                "constraint_params": {"p": [1.0, 4.0, 8.0][:n_p]},
            },
        },
        "output": {"keep": "metrics"},
    }
    res = cpfw.compare(spec, executor="serial", quiet=True)
    df = metrics_frame(res)
    cells = last_summary["total"]
    assert len(df) == cells == n_runs * n_theta * (1 + n_p)
    assert int(df["failed"].sum()) == last_summary["failed"]
    assert int(res["failed"].where(own_cells(res)).sum()) == last_summary["failed"]
    assert df.loc[df["filter"] == "PF", "p"].isna().all()
    assert df.loc[df["filter"] == "CPF", "p"].notna().all()
