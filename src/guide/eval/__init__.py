"""Benchmarks: the paper's four settings, metrics, baselines, tables, plots and reports."""

from guide.eval.metrics import concat_logs, summarize, wilson_interval
from guide.eval.tables import anchor_table, main_table, sr_ci_table

__all__ = [
    "anchor_table",
    "concat_logs",
    "main_table",
    "sr_ci_table",
    "summarize",
    "wilson_interval",
]
