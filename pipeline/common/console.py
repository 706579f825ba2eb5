"""Short plain-text tables for the terminal (the end-of-command summaries)."""

from __future__ import annotations

import math

__all__ = ["fmt", "prediction_table", "table"]


def table(headers: list[str], rows: list[list], title: str | None = None) -> str:
    """A fixed-width text table; floats are printed as given (format them before)."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
    out = [title] if title else []
    out += [line(cells[0]), "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]]
    return "\n".join(out)


def fmt(value, digits: int = 3) -> str:
    """A number with ``digits`` decimals, '-' for None or NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def prediction_table(d: dict, with_friction: dict | None = None) -> str:
    """Table III style summary of a ``pipeline model --json`` dictionary; ``with_friction``
    adds the effective masses (kg) with the joints static friction holds at the start locked."""
    name = d["attitude"] or "joints " + ", ".join(f"{v:g}" for v in d["joints_deg"])
    m = d["effective_mass_kg"]
    f = with_friction or {}
    labels = [("space", "space (all joints free)"), ("plane", "plane (joints 2, 4, 6 free)"),
              ("joint4_locked", "joint 4 locked (2, 6 free; paper: 'Joint 4 free')"),
              ("joint4_only", "joint 4 only free")]
    masses = table(["effective mass (kg)", "free", "static friction on"],
                   [[label, fmt(m[k], 2), fmt(f.get(k), 2)] for k, label in labels],
                   title=f"{name}: joints_deg = [{', '.join(f'{v:g}' for v in d['joints_deg'])}]")
    th, si = d["theory"], d["simulation"]
    rows = [["ejection time t_r (s)", fmt(th["ejection_time_s"], 4), fmt(si["ejection_time_s"], 4)],
            ["ejection velocity (mm/s)", fmt(th["ejection_velocity_mm_s"], 1), fmt(si["ejection_velocity_mm_s"], 1)]]
    for j in th["joint_change_at_separation_deg"]:
        rows.append([f"joint {j} change at t_r (deg)", fmt(th["joint_change_at_separation_deg"][j], 3),
                     fmt(si["joint_change_at_separation_deg"][j], 3)])
    rows += [["stable instant t_s (s)", fmt(th["stable_time_s"], 3), fmt(si["stable_time_s"], 3)],
             ["stable velocity (mm/s)", fmt(th["stable_velocity_mm_s"], 1), fmt(si["stable_velocity_mm_s"], 1)],
             ["angular velocity (deg/s)", fmt(th["angular_velocity_deg_s"], 2), fmt(si["angular_velocity_deg_s"], 2)]]
    return masses + "\n\n" + table(["characteristic", "theory", "simulation"], rows)
