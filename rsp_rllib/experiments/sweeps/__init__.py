"""Ray Tune sweeps: grid definitions, Tuner construction, results collection.

- ``grids``: the paper's sweeps (``paper_grid``, ``beta_sweep``, ``ablation``) and
  :func:`plan_sweep`, which sizes and validates one;
- ``tuner``: one Tune experiment per Algorithm class, run or resumed;
- ``results``: ResultGrids -> one tidy Parquet dataset partitioned by sweep;
- ``cli``: the options shared by ``rsp-rllib sweep`` and ``tune_sweeps/*.py``.

Nothing here imports Ray Tune on import of the package.
"""

from rsp_rllib.experiments.sweeps.grids import (
    SWEEPS,
    Run,
    SweepPlan,
    get_sweep,
    plan_sweep,
)

__all__ = ["SWEEPS", "Run", "SweepPlan", "get_sweep", "plan_sweep"]
