"""The full (not ``--quick``) report of the built-in quadcopter, end to end through the CLI.

The quick report is tested in ``test_report.py``; the full path computes what quick mode
skips (X_15 of x and y exactly, the NMPC terminal design with every Lyapunov margin, the
robust design's larger sample counts), and once ended in an internal error that no quick
test could see. Slow (about three minutes): ``MPCVERIFY_SLOW=1``.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = 20

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    r = subprocess.run([sys.executable, "-m", "reports.cli", "report", "--samples", str(SAMPLES),
                        "--workers", "2", "--out", str(out / "report.pdf")],
                       cwd=ROOT, capture_output=True, text=True, timeout=1800)
    return r, out


def test_full_report_ends_with_a_verdict_not_an_error(full_report):
    r, out = full_report
    # 1 = the seed design fails checks (it does); 3 would be an internal error
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    assert "overall: FAIL" in r.stdout
    assert (out / "report.pdf").stat().st_size > 100_000
    from mpcverify.results import load_json

    results = load_json(out / "report.json")
    assert results.verdict == "fail"


def test_full_report_computes_the_seed_horizon_feasible_sets_exactly(full_report):
    _, out = full_report
    data = json.loads((out / "report.json").read_text())
    assert data["meta"]["quick"] is False and data["meta"]["samples"] == SAMPLES
    feasible = data["sections"]["feasible_sets"]
    for name in ("x", "y"):
        row = feasible[name]
        assert len(row["facets_per_step"]) == 16, row.get("reason")  # K_0 = Xf ... K_15
        assert "X_15 = K_15, computed exactly, every facet certified" in row["returned"]
        assert row["certified_per_step"][-1] == row["facets_per_step"][-1]
        assert row["volume"] is None or row["volume"] > 0
    for name in ("z", "yaw"):
        assert "computed exactly" in feasible[name]["returned"]


def test_full_report_runs_every_campaign_at_the_requested_size(full_report):
    _, out = full_report
    data = json.loads((out / "report.json").read_text())
    sections = data["sections"]
    sizes = {f"campaigns/{k}": c["trajectories"] for k, c in sections["campaigns"].items()}
    sizes |= {f"nonlinear/{k}": c["trajectories"] for k, c in sections["nonlinear_campaigns"].items()}
    sizes |= {f"robust/{k}": c["trajectories"] for k, c in sections["robust_design"]["campaigns"].items()}
    assert {"robust/certified", "robust/larger"} <= set(sizes)
    assert set(sizes.values()) == {SAMPLES}, sizes
    from reports.config import load_config

    share = load_config(ROOT / "reports" / "builtin" / "quadcopter.toml").quadcopter.nmpc_campaign_share
    nmpc = {k: c["trajectories"] for k, c in sections["nmpc_terminal"]["campaigns"].items()}
    assert len(nmpc) == 2 and set(nmpc.values()) == {max(1, round(share * SAMPLES))}, nmpc


def test_full_report_certifies_the_robust_design_and_the_nmpc_terminal_ingredients(full_report):
    _, out = full_report
    data = json.loads((out / "report.json").read_text())
    robust = [c for c in data["checks"] if c["section"] == "robust_design"]
    # the certificate and the certified region's campaign pass; beyond it (the larger region)
    # the robust MPCs have no answer at most start states: a finding, not a contradiction
    certified = [c for c in robust if c.get("case") != "larger_region"]
    assert len(certified) > 20 and {c["verdict"] for c in certified} == {"pass"}, [
        (c["id"], c["verdict"]) for c in certified if c["verdict"] != "pass"]
    larger = {c["id"]: c["verdict"] for c in robust if c.get("case") == "larger_region"}
    assert set(larger.values()) <= {"pass", "fail", "inconclusive"}
    assert all(v != "fail" for k, v in larger.items() if not k.endswith("initial_feasibility"))
    certificate = {c["id"]: c["verdict"] for c in data["checks"]
                   if c["section"] == "nmpc_terminal" and ".terminal." in c["id"]}
    assert {"nmpc_terminal.terminal.input_admissible",
            "nmpc_terminal.terminal.lyapunov_decrease"} <= set(certificate), certificate
    assert set(certificate.values()) == {"pass"}, certificate
    ids = [(c["section"], c["subsystem"], c["id"], c.get("design"), c.get("case"))
           for c in data["checks"]]
    assert len(ids) == len(set(ids))  # each check once
