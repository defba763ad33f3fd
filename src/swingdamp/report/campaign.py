"""The campaign report: heat maps of swing settling (in swing periods) per controller over the
grid, and the table of every point, in ``report.html`` beside ``campaign.json`` (self-contained;
each point's own report is linked where it was written).

A point's figure in the heat maps is the median over its steps of ``swing_periods`` (a step
whose swing never settled counts as never: JSON's null for a swing settling), and over seeds
the median of the points' figures; a point that failed before its figures is '-'.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from swingdamp.plan.flight_plan import DEFAULT_CONTROLLERS
from swingdamp.report import figures
from swingdamp.report.html import _png, figure_html, page, table_html
from swingdamp.report.metrics import format_value

REPORT = "report.html"


def settling_periods(steps: list[dict]) -> float:
    """Median swing settling over a controller's steps, in swing periods; inf if it never
    settled in most steps, nan without figures (or without a known swing period)."""
    vals = []
    for s in steps or []:
        p = s.get("swing_periods")
        if p is None:
            p = math.inf if s.get("swing_settling_s") is None else math.nan
        vals.append(float(p))
    vals = [v for v in vals if not math.isnan(v)]
    return float(np.median(vals)) if vals else math.nan


def grid_values(summary: dict) -> tuple[list[str], list[list[float]], dict[str, np.ndarray]]:
    """(axis names, axis values, controller -> array over the first two axes)."""
    grid = summary["grid"]
    names = list(grid)
    axes = [list(grid[n]) for n in names]
    rows_ax, cols_ax = (axes + [[None], [None]])[:2]
    controllers = sorted({c for p in summary["points"] for c in (p.get("controllers") or {})},
                         key=lambda c: (DEFAULT_CONTROLLERS.index(c) if c in DEFAULT_CONTROLLERS else 9, c))
    out = {}
    for c in controllers:
        cells = {}
        for p in summary["points"]:
            r = p["params"].get(names[0]) if names else None
            k = p["params"].get(names[1]) if len(names) > 1 else None
            steps = (p.get("controllers") or {}).get(c)
            cells.setdefault((r, k), []).append(settling_periods(steps) if steps else math.nan)
        arr = np.full((len(rows_ax), len(cols_ax)), np.nan)
        for i, r in enumerate(rows_ax):
            for j, k in enumerate(cols_ax):
                v = [x for x in cells.get((r, k), []) if not math.isnan(x)]
                arr[i, j] = float(np.median(v)) if v else math.nan
        out[c] = arr
    return names, [rows_ax, cols_ax], out


def write_campaign_report(out_dir: str | Path, summary: dict) -> Path:
    out = Path(out_dir)
    names, (rows_ax, cols_ax), values = grid_values(summary)
    body = [f"<h1>swingdamp campaign: {html.escape(out.name)}</h1>",
            f'<p class="status">{html.escape(summary["status"])}</p>',
            table_html(["", ""], [["points", len(summary["points"])], ["flown this run", summary["flown"]],
                                  ["already done (resumed)", summary["reused"]],
                                  ["seconds this run", f"{summary['seconds']:.0f}"],
                                  *[[f"grid: {n}", ", ".join(f"{v:g}" for v in vals)]
                                    for n, vals in summary["grid"].items()]], "overview", "overview")]
    label = {"payload_mass": "payload mass (kg)", "cable_length": "cable length (m)"}
    fig = figures.settling_heatmaps([r if r is not None else 0 for r in rows_ax],
                                    [c if c is not None else 0 for c in cols_ax], values,
                                    title="swing settling, median over steps and seeds (swing periods)",
                                    row_label=label.get(names[0], names[0]) if names else "",
                                    col_label=label.get(names[1], names[1]) if len(names) > 1 else "")
    if fig is not None:
        png = _png(fig)
        (out / "settling-heatmaps.png").write_bytes(png)
        body.append("<h2>Swing settling over the grid</h2>")
        body.append(figure_html(png, "settling-heatmaps", "Swing settling in swing periods per controller over "
                                                          "the grid (never: the swing did not settle; -: no figure)"))
    controllers = list(values)
    rows = []
    for p in summary["points"]:
        ctls = p.get("controllers") or {}
        cells = [format_value(settling_periods(ctls[c]) if ctls.get(c) else math.nan, "{:.1f}") for c in controllers]
        peaks = [format_value(ctls[c][0].get("peak_theta_deg") if ctls.get(c) else math.nan, "{:.1f}")
                 for c in controllers]
        link = p["folder"] + "/report.html" if (out / p["folder"] / "report.html").is_file() else ""
        rows.append([p["id"], p["status"], *cells, *peaks, link])
    body.append("<h2>Points</h2>")
    body.append(table_html(["point", "status", *[f"{c} swing periods" for c in controllers],
                            *[f"{c} peak |theta| step 1 (deg)" for c in controllers], "point report"], rows,
                           "points", "every point (figures per step in campaign.csv)"))
    path = out / REPORT
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(page(f"swingdamp campaign {out.name}", body))
    tmp.replace(path)
    return path
