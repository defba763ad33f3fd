"""The run report: ``report.html`` (self-contained: every figure embedded as a data: URI, no
script, no network at view time) and the PNGs beside it, from a run folder on disk.

:func:`write_report` is called by every mission at its end and by ``swingdamp report RUN_DIR``
for any run folder, an aborted one included (the figures and tables come from its logs).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

from swingdamp.frames import along
from swingdamp.report import figures
from swingdamp.report.metrics import FIELDS, format_value
from swingdamp.report.run import RunRecord, load_run

REPORT = "report.html"

CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1400px;color:#222;padding:0 1em}
h1{font-size:1.6em}h2{font-size:1.25em;margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:0.6em 0 1.2em 0;font-size:0.9em}
th,td{border:1px solid #ccc;padding:0.25em 0.6em;text-align:right}
th:first-child,td:first-child{text-align:left}
thead th{background:#f3f3f3}
.status{font-weight:bold}.failed{color:#b00}.degraded{color:#b60}.ok{color:#060}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:0.85em;color:#555}
pre{background:#f7f7f7;padding:0.6em;overflow-x:auto;font-size:0.8em}
"""


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def figure_html(png: bytes, name: str, caption: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure id="fig-{name}"><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)} ({name}.png)</figcaption></figure>")


def table_html(header: list[str], rows: list[list], table_id: str, caption: str | None = None) -> str:
    esc = lambda x: html.escape(str(x))
    out = [f'<table id="{table_id}">']
    if caption:
        out.append(f"<caption>{esc(caption)}</caption>")
    out.append("<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead><tbody>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def page(title: str, body: list[str]) -> str:
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{CSS}</style></head><body>{''.join(body)}</body></html>\n")


def _status_class(status: str) -> str:
    s = status.split(":")[0]
    return s if s in ("ok", "failed", "degraded") else "failed" if s != "interrupted" else "degraded"


def _speed(run: RunRecord) -> float | None:
    meta = run.meta or {}
    if meta.get("speed"):
        return float(meta["speed"])
    cmd = meta.get("command") or []
    if "--speed" in cmd:
        try:
            return float(cmd[cmd.index("--speed") + 1])
        except (IndexError, ValueError):
            return None
    return None


def metrics_tables(run: RunRecord) -> list[str]:
    """One table per step: every figure of merit (rows) for every controller (columns)."""
    if not run.controllers:
        return ["<p>No damping flight in this run.</p>"]
    steps = sorted({s["step"] for c in run.controllers for s in c.steps})
    out = []
    names = [c.name for c in run.controllers]
    for k in steps:
        by = {c.name: next((s for s in c.steps if s["step"] == k), {}) for c in run.controllers}
        rows = [[label] + [format_value(by[n].get(key, math.nan), fmt) for n in names] for key, label, fmt in FIELDS]
        w = run.schedule.windows[k - 1]
        out.append(table_html(["figure of merit"] + names, rows, f"metrics-step-{k}",
                              f"step {k}: {along(*w.v_from, run.unit):+g} -> {along(*w.v_to, run.unit):+g} m/s "
                              f"(along {run.axis})"))
    out.append("<p>Velocity figures read the velocity on its 0.3 s average: an excursion from the 2 % band "
               "counts only past 3 sigma of that average's noise (measured from the log at rest before the "
               "step); overshoot on the same average. Swing band 1 degree. T* is the noise-free minimum "
               "swing-free transfer time at the controller's own peak swing.</p>")
    missing = [c.name for c in run.controllers if not c.steps]
    if missing:
        out.append(f"<p>No finished step for {', '.join(missing)} (the flight stopped before the end of a step).</p>")
    return out


def model_table(run: RunRecord) -> str:
    from swingdamp.fit.model import ModelKind
    from swingdamp.fit.physical import params_from_model

    fits = run.summary.get("fits", {})
    rows = []
    for key, m in run.models.items():  # the first axes' by kind, then the second axes'
        kind = m.kind
        s = fits.get(key, {})
        v = m.validation or {}
        q = s.get("q", m.n_delays if kind is ModelKind.DELAY else "-")
        p = s.get("p", m.params.get("svd_rank", m.n_states) if kind is ModelKind.DELAY else "-")
        mp = l = "-"
        if kind is ModelKind.PHYSICAL:
            pp = params_from_model(m)
            mp, l = f"{pp.payload_mass_kg:.3f}", f"{pp.cable_length_m:.3f}"
        nm = v.get("nmae", s.get("nmae"))
        rows.append([m.method, kind.value, m.axis or "N", run.model_files.get(key, ""), format_value(nm, "{:.4f}"), q, p, mp, l,
                     format_value(v.get("spectral_radius", s.get("spectral_radius")), "{:.4f}"),
                     v.get("train_samples", "-"), v.get("test_samples", "-")])
    return table_html(["method", "kind", "axis", "file", "test NMAE", "q", "p", "m_p (kg)", "l (m)", "spectral radius",
                       "train samples", "test samples"], rows, "models", "identified models")


def loop_table(run: RunRecord) -> str:
    """The companion's own real-time figures per stage (swingdamp.loop_monitor), if the run kept them."""
    loop = run.summary.get("loop") or {}
    if not loop:
        return "<p>This run kept no figures of its event loop.</p>"
    rows = [[stage, format_value(f.get("stall_max_ms"), "{:.1f}"), format_value(f.get("lateness_p999_ms"), "{:.2f}"),
             format_value(f.get("cpu_us_per_tick"), "{:.0f}"), format_value(f.get("cpu_pct_1x"), "{:.1f}"),
             f.get("ticks", "-")] for stage, f in loop.items()]
    caption = ("the companion's event loop per stage: longest stall (ms), tick lateness p99.9 (ms, from the "
               "position that starts a tick to the setpoint sent), CPU per 30 ms tick (us) and % of one core at 1x"
               + ("" if loop.get("overall", {}).get("lag_sampled", True) else "; lockstep: no wall-clock deadline, "
                  "CPU only (the plant's included)"))
    return table_html(["stage", "stall max (ms)", "lateness p99.9 (ms)", "CPU (us/tick)", "% core at 1x", "ticks"],
                      rows, "loop", caption)


def provenance_table(run: RunRecord) -> str:
    meta = run.meta or {}
    plan = run.plan or meta.get("plan") or {}
    scen = meta.get("scenario") or run.summary.get("scenario") or {}
    rows = [["run folder", str(run.path)], ["plan", f"{plan.get('name', '-')} ({plan.get('source', '-')})"],
            ["plant", meta.get("plant", meta.get("connection", "-"))]]
    if isinstance(scen, dict) and scen:
        pay = scen.get("payload", {})
        rows += [["scenario", scen.get("name", "-")], ["plant seed", scen.get("seed", "-")],
                 ["payload", f"{pay.get('mass_kg', '-')} kg on {pay.get('cable_length_m', '-')} m"]]
    gen = (plan.get("identification") or {}).get("generated")
    if gen:
        rows.append(["identification steps seed", gen.get("seed", "-")])
    for k, v in sorted((meta.get("versions") or {}).items()):
        rows.append([f"version: {k}", v])
    rows.append(["started", meta.get("start_time", "-")])
    return table_html(["item", "value"], rows, "provenance", "provenance")


def overview_table(run: RunRecord) -> str:
    s = run.summary
    rows = [["status", run.status]]
    if s.get("loop_latency_ms") is not None:
        rows.append(["measured loop latency (ms, one way)", format_value(s["loop_latency_ms"], "{:.1f}")])
    if run.identification is not None:
        rows.append(["identification log", f"identification.csv ({len(run.identification)} rows, "
                                            f"{run.identification.meta.get('status', '')})"])
    for c in run.controllers:
        rows.append([f"damping {c.name}", f"{Path(c.log.meta.get('source', '')).name} ({len(c.log)} rows, "
                                          f"{c.status})"])
    for name, d in (s.get("designs") or {}).items():
        if "shaper" in d:
            rows.append([f"{name} design", f"{d['shaper']} shaper: f_d {d['f_d_hz']:.3f} Hz, zeta {d['zeta']:.3f} "
                                           f"(the swing under PX4's velocity PID), impulses at "
                                           f"{', '.join(f'{t:.2f}' for _, t in d['impulses'])} s"])
            continue
        rows.append([f"{name} design", f"designed for {d['designed_for_s'] * 1e3:.0f} ms of loop delay, tolerates "
                                       f"{format_value(d.get('tolerates_s', math.nan) * 1e3, '{:.0f}')} ms"])
    if run.swing_period_s:
        rows.append(["swing period (physical model)", f"{run.swing_period_s:.2f} s"])
    for w in s.get("warnings") or []:
        rows.append(["warning", w])
    return table_html(["", ""], rows, "overview", "overview")


def write_report(run_dir: str | Path, say=lambda m: None) -> Path:
    """Write ``report.html`` and the PNGs into the run folder; returns the report's path.
    Raises :class:`swingdamp.report.run.RunFolderError` for a folder that is not a run."""
    run = load_run(run_dir)
    out = run.path
    status = run.status
    body = [f"<h1>swingdamp run: {html.escape(out.name)}</h1>",
            f'<p class="status {_status_class(status)}">{html.escape(status)}</p>', overview_table(run)]
    drawn = [("step-responses", "Velocity step responses (top) and the payload swing angle under them, every "
                                "controller overlaid", lambda: figures.step_responses(run)),
             ("acceleration-setpoints", "Acceleration setpoints per step", lambda: figures.acceleration_setpoints(run)),
             ("identification-fit", "Identification: each model against the held-out test data, open-loop runs",
              lambda: figures.identification_fit(run)),
             ("swing-spectrum", "Swing spectrum of the identification flight, FFT peak and estimated length",
              lambda: figures.swing_spectrum(run)),
             ("compute-time", "Controller compute time per tick", lambda: figures.compute_times(run, _speed(run))),
             ("transfer-limit", "Transfer time (the later of 2 % velocity and 1-degree swing settling) against "
                                "peak swing on the first step, filled; swing settling alone, hollow; the line: the "
                                "physical limit T* as the peak-swing bound varies (the identified grey box under "
                                "the plan's acceleration and slew bounds)", lambda: figures.run_transfer_limit(run))]
    figs = {}
    for name, caption, draw in drawn:
        say(f"report: drawing {name}")
        fig = draw()
        if fig is None:
            continue
        png = _png(fig)
        (out / f"{name}.png").write_bytes(png)
        figs[name] = figure_html(png, name, caption)
    body.append("<h2>Damping: step responses</h2>")
    body += [figs[n] for n in ("step-responses", "acceleration-setpoints") if n in figs]
    body.append("<h2>Figures of merit (DESIGN.md section 8)</h2>")
    body += metrics_tables(run)
    if "transfer-limit" in figs:
        body.append(figs["transfer-limit"])
    body.append("<h2>Identification and models</h2>")
    body.append(model_table(run))
    body += [figs[n] for n in ("identification-fit", "swing-spectrum") if n in figs]
    body.append("<h2>Compute time</h2>")
    body.append(figs.get("compute-time", "<p>No acceleration controller flew in this run.</p>"))
    body.append(loop_table(run))
    body.append("<h2>Provenance</h2>")
    body.append(provenance_table(run))
    if run.plan:
        body.append("<details><summary>the flight plan as flown</summary><pre>"
                    + html.escape(json.dumps(run.plan, indent=1, default=str)) + "</pre></details>")
    path = out / REPORT
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(page(f"swingdamp {out.name}", body))
    tmp.replace(path)
    return path
