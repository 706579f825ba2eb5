"""Report stage: Table III / IV style comparisons, figures, HTML and PDF pages.

``tables`` (tidy DataFrames from typed results, edge units in the column names), ``figures``
(matplotlib Figures), ``frame`` (the annotated frame and contact sheet), ``pages`` (jinja2
HTML and WeasyPrint PDF), ``paper`` (the paper's Tables III/IV as labelled references).
"""

from pipeline.report.figures import (fig_angular_velocity, fig_base_velocity, fig_calibration, fig_image,
                                     fig_joints, fig_tracking_quality, save_figure, save_image)
from pipeline.report.pages import Table, render_html, write_page, write_pdf, write_tables
from pipeline.report.tables import (COVERAGE_K, MASS_SETS, REPORT_JOINTS, THEORY_UNCERTAINTY, VV20_NOTE,
                                    attitude_table,
                                    campaign_table_iii, campaign_table_iv, mass_table,
                                    measured_attitude_deg, metadata_table, orbit_table, paper_iv_rows, paper_table_iii,
                                    paper_table_iv, table_iii, table_iv, unc, velocity_budget_table)

__all__ = ["COVERAGE_K", "MASS_SETS", "REPORT_JOINTS", "THEORY_UNCERTAINTY", "Table", "VV20_NOTE", "attitude_table",
           "campaign_table_iii", "campaign_table_iv", "fig_angular_velocity",
           "fig_base_velocity", "fig_calibration", "fig_image", "fig_joints", "fig_tracking_quality",
           "mass_table", "measured_attitude_deg", "metadata_table", "orbit_table", "paper_iv_rows", "paper_table_iii",
           "paper_table_iv", "render_html", "save_figure", "save_image", "table_iii", "table_iv", "unc",
           "velocity_budget_table", "write_page", "write_pdf", "write_tables"]
