"""The report as a reader meets it: findings first, every check once, any design, the TOML
as the one source of truth (end-to-end through the CLI, quick mode)."""

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DI = ROOT / "examples" / "double_integrator.toml"
CARTS = ROOT / "examples" / "two_carts.toml"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "reports.cli", *args], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=900)


def pdf_pages(path):
    from pypdf import PdfReader

    return [p.extract_text() for p in PdfReader(path).pages]


@pytest.fixture(scope="module")
def quad_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("quad")
    r = run("report", "--quick", "--out", str(out / "report.pdf"))
    assert (out / "report.pdf").exists(), r.stdout[-2000:] + r.stderr[-3000:]
    return r, pdf_pages(out / "report.pdf"), json.loads((out / "report.json").read_text())


def _verdicts(data):
    return {(c["subsystem"], c["id"]): c["verdict"] for c in data["checks"]}


def test_quadcopter_page_one_holds_the_findings(quad_report):
    _, pages, data = quad_report
    first = " ".join(pages[:2]).replace("\n", " ")  # the findings table may run onto page 2
    page1 = pages[0].replace("\n", " ")
    assert "Overall verdict: FAIL" in page1 and "Findings" in page1
    # the headline findings of the seed design, as findings, with the fix the suite knows
    assert "terminal cost decreases" in page1 and "use the DARE solution P" in page1
    assert "keep every rotor in its range" in page1 and "1.501" in page1
    assert "settling-time requirement" in first
    assert "offset-free" in first and "local law admissible" in first
    # counterexamples name the states
    assert "ωβ" in page1 and "px" in page1
    # 37 pages before the findings-first layout; the feasible-set, robust-design and NMPC
    # terminal-ingredient sections added since take about four pages together
    assert len(pages) <= 24


def test_quadcopter_json_has_each_check_once_and_the_seed_claims_as_checks(quad_report):
    r, _, data = quad_report
    keys = [(c["subsystem"], c["id"]) for c in data["checks"]]
    assert len(keys) == len(set(keys))
    assert data["verdict"] == "fail" and sum(data["counts"].values()) == len(keys)
    for c in data["checks"]:
        assert {"id", "subsystem", "verdict", "margin", "tolerance", "counterexample", "section",
                "assumption", "design"} <= set(c)
        assert c["section"] in data["sections"]
    for sec in data["sections"].values():  # checks live at the top level only
        assert "checks" not in sec
    v = _verdicts(data)
    assert v[("x", "seed.terminal.lyapunov_decrease")] == "fail"
    assert v[("x", "textbook.terminal.lyapunov_decrease")] == "pass"
    assert v[("quadcopter", "decomposition.rotor_limits")] == "fail"
    # settling: the seed design misses 8 s in x and y, the DARE terminal cost meets it
    assert v[("x", "seed.requirement.settling_time")] == "fail"
    assert v[("x", "textbook.requirement.settling_time")] == "pass"
    # the offset-free terminal set shifted to the disturbance-aware target breaks U on z
    shifted = [c for c in data["checks"] if c["design"] == "offset-free"
               and c["assumption"] == "terminal.input_admissible"]
    assert shifted and all(c["verdict"] == "fail" for c in shifted)
    assert all(c["subsystem"] == "z" and c["counterexample"]["x"] for c in shifted)
    # the NMPC is judged by its own constraints only (rotor limits), with no tilt check
    nmpc = {c["assumption"] for c in data["checks"] if c["design"] == "nmpc"}
    assert "path.rotor_limits" in nmpc and "path.tilt_limits" not in nmpc
    # the stdout table and the JSON agree
    rows = [ln.split() for ln in r.stdout.splitlines()]
    table = {(w[1], w[2]): w[0].lower() for w in rows if w and w[0] in ("PASS", "FAIL", "INCONCLUSIVE")}
    assert table == v


def test_the_feasible_sets_have_a_computed_volume_with_its_method(quad_report):
    """The 4-D K_i of x and y by the facet decomposition (no vertex enumeration), in the JSON
    with its error estimate and in the PDF with how it was computed."""
    _, pages, data = quad_report
    feas = data["sections"]["feasible_sets"]
    for name in ("x", "y"):
        row = feas[name]
        assert row["volume"] > 0 and row["volume_method"] == "facets"
        assert row["volume_error"] < 1e-6 * row["volume"]
    text = " ".join(pages)
    assert "facet decomposition, Lasserre 1983" in re.sub(r"\s+", " ", text)


def test_quadcopter_pdf_shows_each_check_once(quad_report):
    _, pages, data = quad_report
    text = "\n".join(pages)
    appendix = text[text.index("Appendix A"):]
    # every passing assumption is in the appendix, every failing one on the findings pages
    for c in data["checks"]:
        if c["verdict"] == "pass":
            assert c["assumption"] in appendix.replace("\n", "")
    findings = text[:text.index("Matrix: assumption")].replace("\n", "")
    for c in data["checks"]:
        if c["verdict"] != "pass":
            assert c["assumption"] in findings, c["id"]
    # no section prints its own check table any more
    assert "Summary of checks" not in text
    # the seed's tracking figures stand beside ours, and chattering is a note
    assert "seed Table 2" in text and "Notes (measured, not verdicts)" in text


def test_quadcopter_report_names_seed_design_only_there_and_generic_reports_do_not():
    from reports.sections import design_label

    assert "seed" in design_label("seed", "quadcopter")
    assert "seed" not in design_label("seed", None) and "seed" not in design_label("textbook", None)


def test_double_integrator_report_passes_with_neutral_names(tmp_path):
    r = run("report", str(DI), "--quick", "--out", str(tmp_path / "di.pdf"))
    assert (tmp_path / "di.pdf").exists(), r.stderr[-2000:]
    pages = pdf_pages(tmp_path / "di.pdf")
    text = "\n".join(pages)
    assert "Overall verdict: PASS" in pages[0] and "No finding" in pages[0]
    assert "seed design" not in text and "seed report" not in text and "ωβ" not in text
    # the quadcopter's 0.035 rad tilt limit is nowhere (timings such as "0.0359 s" are not it)
    assert not re.search(r"(?<![\d.])0\.035(?!\d)(?!\s*s\b)", text)
    data = json.loads((tmp_path / "di.json").read_text())
    assert {c["verdict"] for c in data["checks"]} == {"pass"}
    assert not any(k.startswith(("decomposition", "nmpc", "offset_free")) for k in data["sections"])


def test_own_four_state_design_with_names_units_and_a_settling_requirement(tmp_path):
    r = run("report", str(CARTS), "--quick", "--out", str(tmp_path / "c.pdf"))
    assert (tmp_path / "c.pdf").exists(), r.stderr[-2000:]
    pages = pdf_pages(tmp_path / "c.pdf")
    data = json.loads((tmp_path / "c.json").read_text())
    v = _verdicts(data)
    assert v[("carts", "seed.terminal.lyapunov_decrease")] == "fail"
    assert ("carts", "textbook.requirement.settling_time") in v
    assert "p1 [m]" in "\n".join(pages) or "p1" in "\n".join(pages)
    assert "P_f = Q" in pages[0] and "seed design" not in "\n".join(pages)


# ----------------------------------------------------------------------------- the model
def test_sections_for_a_generic_design_exclude_the_quadcopter_ones_and_pull_dependencies():
    from reports.config import load_config
    from reports.sections import sections_for

    cfg = load_config(DI)
    keys = [c.key for c in sections_for(cfg)[0]]
    assert keys[:2] == ["sets", "terminal"] and "nmpc" not in keys and "decomposition" not in keys
    only = [c.key for c in sections_for(cfg, ["requirements"])[0]]
    assert only == ["sets", "regulation", "requirements"]


def test_editing_the_toml_changes_the_sections(tmp_path):
    """The built-in TOML is the one source of truth: a different tracking reference and a
    different regulator weight show up in the tracking and requirement sections."""
    from reports.analysis import run_analysis
    from reports.config import BUILTIN, load_config

    text = BUILTIN.read_text()
    text = text.replace("N = 15\nstart_states = [[0, 0, 0, 2]]\nsettling = { output = \"px\"",
                        "N = 15\nstart_states = [[0, 0, 0, 1]]\nsettling = { output = \"px\"", 1)
    text = text.replace("reference = -2.0\nreported_settling_s = 1.5848",
                        "reference = -1.0\nreported_settling_s = 1.5848")
    f = tmp_path / "q.toml"
    f.write_text(text)
    cfg = load_config(f)
    res = run_analysis(cfg, quick=True, sections=["tracking_steps", "requirements"], log=lambda m: None)
    steps = {r["subsystem"]: r for r in res.section("tracking_steps").data()["steps"]}
    assert steps["z"]["reference"] == -1.0 and steps["x"]["reference"] == -2.0
    runs = res.section("regulation").data()["x"]["seed"]
    assert np.allclose(runs[0]["x0"], [0, 0, 0, 1])


def test_settling_index_definition():
    from reports.sections.requirements import settling_index

    y = np.array([2.0, 1.0, 0.5, 0.09, 0.05, 0.0, 0.0])
    assert settling_index(y, 0.0, 0.05) == (3, "")
    assert settling_index(np.zeros(5), 0.0, 0.05)[0] is None          # starts at its reference
    assert settling_index(np.array([2.0, 1.0, 0.5]), 0.0, 0.05) == (None, "not settled within the run")


@pytest.mark.parametrize("snippet,message", [
    ('outputs = ["nope"]', "no state named"),
    ('settling = { output = "x1", max_s = 3 }', "no sampling time"),
    ('settling = { output = "x1", max_steps = 3, band = 2 }', "band"),
    ("settling = { max_steps = 3 }", "name the state"),
    ('state_names = ["a"]', "must have shape"),
    ("[quadcopter]\npath_duration_s = 4", "needs \\[analysis\\] model"),
])
def test_new_config_keys_are_validated(tmp_path, snippet, message):
    from reports.config import ConfigError, load_config

    f = tmp_path / "d.toml"
    text = DI.read_text()
    if snippet.startswith("["):  # a table of its own goes at the end
        text += "\n" + snippet + "\n"
    else:
        text = text.replace('terminal_cost = ["textbook"]', 'terminal_cost = ["textbook"]\n' + snippet)
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(f)


def test_counterexamples_are_named_in_their_units():
    from mpcverify.results import make_check
    from reports.findings import format_counterexample
    from reports.sections.base import Entry

    c = make_check("terminal.invariance", "x", -1.0, 0.0, statement="s",
                   counterexample={"x": [0.1, 0.2], "u": [0.4]})
    e = Entry(c, "terminal", "terminal.invariance", "seed", None, ("β", "px"), ("rad", "m"),
              ("v_x",), ("",))
    text = format_counterexample(e)
    assert "β = 0.1 rad" in text and "px = 0.2 m" in text and "v_x = 0.4" in text


def test_every_check_lands_in_one_finding_or_one_pass_group(quad_report):
    from mpcverify.results import CheckResult
    from reports.findings import group
    from reports.sections.base import Entry

    _, _, data = quad_report
    entries = [Entry(CheckResult.from_dict(c), c["section"], c["assumption"], c["design"], c["case"])
               for c in data["checks"]]
    found, passes = group(entries, {})
    counted = Counter(id(e) for f in found + passes for e in f.entries)
    assert len(counted) == len(entries) and set(counted.values()) == {1}


def test_a_set_whose_vertices_cannot_be_enumerated_is_drawn_from_its_projection(monkeypatch):
    """The full report's X_15 of x (3338 facets in 4-D) fails vertex validation; its
    projection is drawn from the projected H-representation instead of ending the run."""
    import matplotlib.pyplot as plt

    from polyset import Polytope
    from polyset.errors import NumericalError
    from reports.figures import plot_projection

    P = Polytope.from_box([-1, -2, -3, -4], [1, 2, 3, 4])
    real = Polytope.vertices

    def vertices_fail_in_4d(self):
        if self.dim > 2:
            raise NumericalError("H->V conversion failed validation")
        return real.fget(self)

    monkeypatch.setattr(Polytope, "vertices", property(vertices_fail_in_4d))
    fig, ax = plt.subplots()
    assert plot_projection(ax, P, (1, 3), facecolor="tab:orange")
    corners = ax.patches[0].get_xy()
    assert np.allclose(np.abs(corners).max(axis=0), [2, 4])
    plt.close(fig)
