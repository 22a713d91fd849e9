"""Results -> tables and plots."""

from rsp_rllib.report.curves import load_runs, plot_curves, summary_table

__all__ = ["load_runs", "plot_curves", "summary_table"]
