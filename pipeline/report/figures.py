"""The report's figures: matplotlib, object API (no global state), SI data in, edge units on
the axes. Each function takes tidy DataFrames and returns a Figure."""

from __future__ import annotations

import base64
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.report.tables import REPORT_JOINTS

__all__ = ["MAX_TEST_POINTS", "SOURCE_STYLE", "fig_angular_velocity", "fig_base_velocity", "fig_calibration",
           "fig_image", "fig_joints", "fig_tracking_quality", "save_figure", "save_image"]



# --------------------------------------------------------------------------------------------
# figures (matplotlib, object API: no global state)


SOURCE_STYLE = {"test": dict(color="0.35", ls="none", marker="o", ms=2, label="test (tracked)"),
                "simulation": dict(color="tab:orange", ls="-", label="S (simulation)"),
                "theory": dict(color="tab:blue", ls="--", label="T (theory)")}
MAX_TEST_POINTS = 250


def _figure(w=6.4, h=3.4):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110, layout="constrained")
    return fig


def _plot_sources(ax, series: pd.DataFrame, column: str, scale: float, label_suffix: str = ""):
    for source, style in SOURCE_STYLE.items():
        d = series[series["source"] == source]
        if column not in d or d[column].isna().all():
            continue
        st = dict(style)
        st["label"] = st["label"] + label_suffix
        if source == "test" and len(d) > MAX_TEST_POINTS:
            d = d.iloc[::int(math.ceil(len(d) / MAX_TEST_POINTS))]
        ax.plot(d["t_s"], d[column] * scale, **st)


def _mark_separation(ax, t_r: float | None):
    if t_r is not None and math.isfinite(t_r):
        ax.axvline(t_r, color="grey", lw=0.8, ls=":")
        ax.annotate("t_r", (t_r, 1), xycoords=("data", "axes fraction"), va="top", ha="left",
                    fontsize=8, color="grey")


def fig_base_velocity(series: pd.DataFrame, t_r: float | None = None):
    """Base velocity along the rail over time, theory / simulation / test (the paper's Fig. 8)."""
    fig = _figure()
    ax = fig.add_subplot()
    _plot_sources(ax, series, "base_velocity_m_s", 1e3)
    _mark_separation(ax, t_r)
    ax.set(xlabel="time from push start (s)", ylabel="base velocity along rail (mm/s)",
           title="Ejection velocity of the movable base (cf. paper Fig. 8)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig_joints(series: pd.DataFrame, t_r: float | None = None):
    """Joint 2 and 4 angle changes over time (the paper's Fig. 10)."""
    fig = _figure(6.4, 4.6)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, j in zip(axes, REPORT_JOINTS):
        _plot_sources(ax, series, f"joint{j}_change_rad", 180 / math.pi)
        _mark_separation(ax, t_r)
        ax.set_ylabel(f"joint {j} change (deg)")
        ax.grid(alpha=0.3)
    axes[0].set_title("Angle changes of joints 2 and 4 (cf. paper Fig. 10)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time from push start (s)")
    return fig


def fig_angular_velocity(series: pd.DataFrame, t_r: float | None = None):
    """The arm's angular velocity about the table normal (the paper's Fig. 9): the movable base's
    rotation rate and, once the arm moves as one body, the ejection angular velocity."""
    fig = _figure()
    ax = fig.add_subplot()
    _plot_sources(ax, series, "base_angular_velocity_rad_s", 180 / math.pi, ", base")
    d = series[series["source"] == "simulation"]
    if "arm_angular_velocity_rad_s" in d and not d["arm_angular_velocity_rad_s"].isna().all():
        ax.plot(d["t_s"], d["arm_angular_velocity_rad_s"] * 180 / math.pi, color="tab:red", lw=1,
                label="S, whole arm L/I about its centre of mass")
    d = series[series["source"] == "theory"]
    if "arm_angular_velocity_rad_s" in d and not d["arm_angular_velocity_rad_s"].isna().all():
        ax.plot(d["t_s"], d["arm_angular_velocity_rad_s"] * 180 / math.pi, color="tab:blue", ls="--", lw=1,
                label="T, ejection angular velocity")
    _mark_separation(ax, t_r)
    ax.set(xlabel="time from push start (s)", ylabel="angular velocity about +y (deg/s)",
           title="Angular velocity of the arm (cf. paper Fig. 9)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig_tracking_quality(quality: pd.DataFrame):
    """Markers seen per body and the fit residual over time; ``quality`` has t_s, body,
    markers_seen and optionally residual_mm or residual_px."""
    fig = _figure(6.4, 4.6)
    axes = fig.subplots(2, 1, sharex=True)
    rcol = next((c for c in quality.columns if c.startswith("residual_")), None)
    for body, d in quality.groupby("body", sort=False):
        axes[0].step(d["t_s"], d["markers_seen"], where="mid", label=str(body), lw=1)
        if rcol is not None and not d[rcol].isna().all():
            axes[1].plot(d["t_s"], d[rcol], lw=0.8, label=str(body))
    axes[0].set(ylabel="markers seen", title="Tracking quality per body")
    axes[0].legend(fontsize=7, ncol=4)
    unit = rcol.split("_", 1)[1] if rcol else "-"
    axes[1].set(ylabel=f"rms fit residual ({unit})", xlabel="time from push start (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig


def fig_image(image: np.ndarray, title: str):
    """An (annotated) RGB or grey frame as a figure."""
    h, w = image.shape[:2]
    fig = _figure(6.4, 6.4 * h / w + 0.4)
    ax = fig.add_subplot()
    ax.imshow(image, cmap="gray" if image.ndim == 2 else None)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    return fig


def fig_calibration(curves: pd.DataFrame, estimates: dict[str, float], truth: float | None = None):
    """J(B) of both objectives, each normalised by its minimum over the grid."""
    fig = _figure()
    ax = fig.add_subplot()
    for col, label, style in (("J_velocity_mm2_s2", "ejection velocity at t_r (paper, Eq. 43)", "o-"),
                              ("J_joints_deg2", "joint angles after t_r (time series)", "s-")):
        y = curves[col].to_numpy(float)
        ax.plot(curves["B_Nms_rad"], y / np.nanmax(y), style, ms=3, label=label)
    for name, b in estimates.items():
        ax.axvline(b, ls=":", lw=1, color="tab:green" if "joint" in name else "tab:purple")
        ax.annotate(f"{name} {b:.3f}", (b, 0.98), xycoords=("data", "axes fraction"), rotation=90,
                    fontsize=7, va="top", ha="right")
    if truth is not None:
        ax.axvline(truth, color="black", lw=1, label=f"true B {truth:g}")
    ax.set(xlabel="joint damping B (N m s/rad)", ylabel="J(B) / max J", title="Damping calibration objectives")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def save_figure(fig, folder: Path, name: str) -> dict:
    """Write ``name``.png; return {"name", "png", "data_uri"} for the HTML page."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return _saved(buf.getvalue(), folder, name)


def save_image(image: np.ndarray, folder: Path, name: str) -> dict:
    """Write an RGB picture (H, W, 3) uint8 as ``name``.png at its own resolution (no figure
    around it: a frame is not redrawn by matplotlib); same return as :func:`save_figure`, but
    the page shows it as a JPEG (quality 92): a photograph-like frame costs the PDF writer a
    fraction of the time as JPEG, and the lossless PNG stays beside the page."""
    import cv2

    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    (folder / f"{name}.png").write_bytes(png.tobytes())
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return {"name": name, "png": f"{name}.png", "data_uri": "data:image/jpeg;base64," + base64.b64encode(jpg).decode()}


def _saved(png: bytes, folder: Path, name: str) -> dict:
    (folder / f"{name}.png").write_bytes(png)
    return {"name": name, "png": f"{name}.png", "data_uri": "data:image/png;base64," + base64.b64encode(png).decode()}
