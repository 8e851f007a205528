"""Reports: Table I / II, the paper side by side, the findings, training curves and provenance.

``write_report(runs_dir, out_dir, recipe_path=None, formats=("markdown", "latex", "csv"), figures=True)``.
"""

from sslbench.report.core import build_report, save_report, write_report

__all__ = ["build_report", "save_report", "write_report"]
