"""The PDF report (reportlab: real, searchable text; figures from matplotlib as PNG).

Written to a temporary file beside the target and renamed, so an interrupted run never
leaves a truncated PDF in place of a good one.
"""

from __future__ import annotations

import io
import os
import tempfile

import numpy as np
from reportlab.lib import colors
from reportlab.lib.pagesizes import A4
from reportlab.lib.styles import getSampleStyleSheet
from reportlab.lib.units import cm
from reportlab.platypus import (
    Image,
    PageBreak,
    Paragraph,
    SimpleDocTemplate,
    Spacer,
    Table,
    TableStyle,
)

from mpcverify.results import overall_verdict

from . import figures

ORDER = {"fail": 0, "inconclusive": 1, "pass": 2}
COLOR = {"fail": colors.HexColor("#f4c7c3"), "inconclusive": colors.HexColor("#fce8b2"),
         "pass": colors.HexColor("#d9ead3")}


def _esc(text) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cex_text(c) -> str:
    if not c.counterexample:
        return ""
    parts = []
    for k, v in list(c.counterexample.items())[:4]:
        arr = np.asarray(v, dtype=object)
        try:
            arr = np.round(np.asarray(v, float), 5).tolist()
        except (TypeError, ValueError):
            arr = v
        parts.append(f"{k}={arr}")
    return "; ".join(parts)[:300]


def _check_table(checks, styles, with_cex=True):
    small = styles["BodyText"].clone("small", fontSize=7, leading=8.5)
    rows = [["verdict", "subsystem", "check", "margin", "tol."] + (["counterexample"] if with_cex else [])]
    for c in sorted(checks, key=lambda c: ORDER[c.verdict]):
        row = [c.verdict.upper(), c.subsystem, Paragraph(_esc(c.id), small), _fmt(c.margin),
               f"{c.tolerance:.0e}"]
        if with_cex:
            row.append(Paragraph(_esc(_cex_text(c)), small))
        rows.append(row)
    widths = [1.6 * cm, 2.0 * cm, 5.4 * cm, 1.7 * cm, 1.3 * cm] + ([5.6 * cm] if with_cex else [])
    t = Table(rows, colWidths=widths, repeatRows=1)
    style = [("FONTSIZE", (0, 0), (-1, -1), 7), ("GRID", (0, 0), (-1, -1), 0.25, colors.grey),
             ("BACKGROUND", (0, 0), (-1, 0), colors.lightgrey), ("VALIGN", (0, 0), (-1, -1), "TOP")]
    for i, c in enumerate(sorted(checks, key=lambda c: ORDER[c.verdict]), start=1):
        style.append(("BACKGROUND", (0, i), (0, i), COLOR[c.verdict]))
    t.setStyle(TableStyle(style))
    return t


def _img(png: bytes, width_cm: float):
    from reportlab.lib.utils import ImageReader

    ir = ImageReader(io.BytesIO(png))
    w, h = ir.getSize()
    return Image(io.BytesIO(png), width=width_cm * cm, height=width_cm * cm * h / w)


def _matrix(M) -> str:
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in np.atleast_2d(M)) + "]"


def write_pdf(res: dict, path) -> None:
    styles = getSampleStyleSheet()
    body, h1, h2 = styles["BodyText"], styles["Heading1"], styles["Heading2"]
    meta = res["meta"]
    checks = res["checks"]
    verdict = overall_verdict(checks)
    n_fail = sum(c.verdict == "fail" for c in checks)
    n_inc = sum(c.verdict == "inconclusive" for c in checks)
    story = [Paragraph("mpcverify report", styles["Title"]),
             Paragraph(_esc(meta["name"]), h2),
             Paragraph(f"Configuration: {_esc(meta['config'])}<br/>Created: {meta['created']}<br/>"
                       f"mpcverify {meta['versions']['mpcverify']}, seed {meta['seed']}, "
                       f"{'quick' if meta['quick'] else 'full'} mode, {meta['samples']} samples x "
                       f"{meta['steps']} steps per campaign", body),
             Spacer(1, 0.4 * cm), Paragraph("Verdict", h1)]
    fails = sorted({c.id.split(".", 1)[-1] + f" ({c.subsystem})" for c in checks if c.verdict == "fail"})
    text = (f"Overall verdict: <b>{verdict.upper()}</b>. {len(checks)} checks: "
            f"{len(checks) - n_fail - n_inc} pass, {n_fail} fail, {n_inc} inconclusive. ")
    if fails:
        text += ("The design does not meet every assumption it relies on. Failing: "
                 + _esc(", ".join(fails[:12])) + (" …" if len(fails) > 12 else "") + ". ")
    text += ("Checks prefixed 'seed.' concern the design exactly as the report states it "
             "(terminal cost x_N'Q x_N); 'textbook.' the corrected design with the DARE solution "
             "P as terminal cost. Every failure lists a counterexample that can be replayed.")
    story += [Paragraph(text, body), PageBreak(), Paragraph("Summary of checks", h1),
              _check_table(checks, styles), PageBreak()]
    for sub in res["subsystems"]:
        s = sub["system"]
        story.append(Paragraph(f"Subsystem {_esc(sub['name'])}", h1))
        X, U = s.X, s.U
        story.append(Paragraph(
            f"States {', '.join(s.state_names)}; input {', '.join(s.input_names)}.<br/>"
            f"A = {_matrix(s.A)}<br/>B = {_matrix(s.B)}<br/>Q = {_matrix(sub['Q'])}, "
            f"R = {_matrix(sub['R'])}, N = {sub['N']}<br/>"
            f"X: {X.n_constraints} inequalities; U: {_matrix(U.bounding_box())}<br/>"
            f"LQR law u = -K x, K = {_matrix(sub['K'])}<br/>"
            f"Terminal set O∞: {sub['terminal'].set.n_constraints} facets, determination index "
            f"{sub['terminal'].iterations}. Feasible set: K_{sub['feasible'].iterations} of "
            f"X_{sub['N']} computed exactly ({sub['feasible'].set.n_constraints} facets)"
            + ("" if sub["feasible"].converged else
               f"; stopped: {_esc(sub['feasible'].details.get('reason', ''))}. Campaign start "
               "states are sampled from this inner set; start-state membership in X_N is "
               "decided exactly by LP") + ".", body))
        story.append(_img(figures.set_figure(sub), 17))
        story.append(Paragraph("Certificates and campaigns", h2))
        story.append(_check_table(sub["checks"], styles))
        rows = [["design", "trajectories", "steps", "failures (rate, 95% upper bound)"]]
        for variant, d in sub["variants"].items():
            camp = d["campaign"]
            fl = ", ".join(f"{k}: {v} ({camp.rate(k):.3f}, ≤{camp.upper_bound(k):.3f})"
                           for k, v in camp.failures.items() if k not in camp.settings.get("skip", ()))
            rows.append([variant, camp.trajectories, camp.steps, Paragraph(_esc(fl), body)])
        t = Table(rows, colWidths=[2 * cm, 2.2 * cm, 1.6 * cm, 11.5 * cm])
        t.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 7),
                               ("GRID", (0, 0), (-1, -1), 0.25, colors.grey)]))
        story += [Spacer(1, 0.3 * cm), t, _img(figures.closed_loop_figure(sub), 17), PageBreak()]
    plant = res["plant"]
    if plant:
        steps = plant.get("tracking_steps")
        if steps:
            story.append(Paragraph("Tracking task: steps to x = y = z = -2 m, yaw = π/4", h1))
            story.append(Paragraph(
                "Each subsystem from rest to its reference with the seed's Table 2 tracking MPC, on "
                "its linear model (Ts = 0.2 s). Settling time: the first time after which the "
                "output stays within 5% of the initial error.", body))
            rows = [["subsystem", "reference", "settling time [s] (5% band)", "final error",
                     "feasible", "in X", "in U"]]
            for name, run in steps.items():
                rows.append([name, _fmt(run["reference"]), _fmt(run["settling_time_s"]),
                             _fmt(run["final_error"]), str(run["feasible"]), str(run["in_X"]),
                             str(run["in_U"])])
            t = Table(rows)
            t.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 7),
                                   ("GRID", (0, 0), (-1, -1), 0.25, colors.grey)]))
            story += [t, _img(figures.tracking_steps_figure(steps), 17), PageBreak()]
        story.append(Paragraph("The nonlinear plant", h1))
        story.append(Paragraph(
            "The four tracking controllers (seed Table 2) merged into rotor commands, the "
            "offset-free z-controller with a -0.1 bias on every rotor, and the nonlinear MPC, each "
            "flown along the 'MPC' path on the nonlinear model (adaptive RK45, rtol 1e-8).", body))
        story.append(Paragraph("Along the 'MPC' path", h2))
        story.append(_img(figures.path_figure(plant), 17))
        story.append(_img(figures.states_inputs_figure(plant), 17))
        keys = list(next(iter(plant["metrics"].values())).keys())
        rows = [["metric"] + list(plant["metrics"])]
        for k in keys:
            rows.append([k] + [_fmt(plant["metrics"][f].get(k)) for f in plant["metrics"]])
        rows.append(["initial_drop_m"] + [_fmt(plant["metrics"][f].get("initial_drop_m"))
                                          for f in plant["metrics"]])
        t = Table(rows)
        t.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 7),
                               ("GRID", (0, 0), (-1, -1), 0.25, colors.grey)]))
        story += [t, Paragraph("Do the certificates carry over to the nonlinear plant?", h2),
                  Paragraph(
                      "Closed-loop campaigns on the nonlinear model from start states uniform on "
                      "the product of the subsystem terminal sets (the linear-model certificates "
                      "hold there for the textbook design). Constraints: |roll|, |pitch| <= 0.035 "
                      "rad and the rotor limits [0, 1.5]. Counts are trajectories that failed; "
                      "the bound is the one-sided 95% Clopper-Pearson upper bound.", body)]
        crit = ["initial_feasibility", "recursive_feasibility", "state_constraints",
                "input_constraints", "lyapunov_decrease", "value_decrease", "convergence"]
        rows = [["design", "n"] + [c.replace("_", " ") for c in crit]]
        for label, camp in plant["campaigns"].items():
            skip = camp.settings.get("skip", ())
            rows.append([label, camp.trajectories] + [
                "n/a" if c in skip else f"{camp.failures[c]} (≤{camp.upper_bound(c):.2f})"
                for c in crit])
        small = body.clone("tiny", fontSize=6.5, leading=8)
        rows = [[Paragraph(_esc(str(c)), small) for c in r] for r in rows]
        t = Table(rows)
        t.setStyle(TableStyle([("GRID", (0, 0), (-1, -1), 0.25, colors.grey)]))
        story += [t, Paragraph("Plant-level checks", h2), _check_table(plant["checks"], styles),
                  PageBreak()]
    story.append(Paragraph("Appendix: numbers", h1))
    rows = [["subsystem", "O∞ facets", "O∞ iterations", "X_N steps computed", "facets", "seconds"]]
    for sub in res["subsystems"]:
        rows.append([sub["name"], sub["terminal"].set.n_constraints, sub["terminal"].iterations,
                     sub["feasible"].iterations, sub["feasible"].set.n_constraints,
                     f"{sub['seconds']:.1f}"])
    t = Table(rows)
    t.setStyle(TableStyle([("FONTSIZE", (0, 0), (-1, -1), 8),
                           ("GRID", (0, 0), (-1, -1), 0.25, colors.grey)]))
    story += [t, Spacer(1, 0.3 * cm), Paragraph(
        "Tolerance policy: " + _esc(meta["tolerance"]) + "<br/>Versions: " + _esc(meta["versions"])
        + f"<br/>Seed: {meta['seed']}; total analysis time {meta['seconds']:.1f} s.", body)]
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".pdf.tmp")
    os.close(fd)
    try:
        SimpleDocTemplate(tmp, pagesize=A4, leftMargin=1.5 * cm, rightMargin=1.5 * cm,
                          topMargin=1.5 * cm, bottomMargin=1.5 * cm,
                          title=f"mpcverify report: {meta['name']}").build(story)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
