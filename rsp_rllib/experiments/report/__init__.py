"""Results -> tables and plots."""

from rsp_rllib.experiments.report.curves import load_runs, plot_curves, summary_table
from rsp_rllib.experiments.report.sweep_report import (
    final_table,
    plot_sweep_curves,
    write_report,
)

__all__ = [
    "final_table",
    "load_runs",
    "plot_curves",
    "plot_sweep_curves",
    "summary_table",
    "write_report",
]
