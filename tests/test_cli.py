"""End-to-end tests of the ``mpcverify`` command line (quick mode)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DI = ROOT / "examples" / "double_integrator.toml"


def cli(capsys, *args):
    """``main(args)`` in this process: (exit code, stdout, stderr)."""
    from reports.cli import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def run(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}   # this tree's packages, whatever the cwd
    return subprocess.run([sys.executable, "-m", "reports.cli", *args], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=900, env=env)


def test_help_is_useful():
    out = run("--help").stdout
    assert "report" in out and "check" in out and "sets" in out and "Exit codes" in out


def test_check_passes_on_a_correct_design(tmp_path):
    r = run("check", str(DI), "--quick", "--json", str(tmp_path / "c.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    data = json.loads((tmp_path / "c.json").read_text())
    assert {c["verdict"] for c in data["checks"]} == {"pass"}


def test_check_fails_on_a_faulty_design_and_the_json_matches_the_table(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(DI.read_text().replace('terminal_cost = ["textbook"]', 'terminal_cost = ["seed"]'))
    r = run("check", str(bad), "--quick", "--json", str(tmp_path / "c.json"))
    assert r.returncode == 1, r.stdout + r.stderr
    data = json.loads((tmp_path / "c.json").read_text())
    failing = {c["id"] for c in data["checks"] if c["verdict"] == "fail"}
    assert "seed.terminal.lyapunov_decrease" in failing
    for line in r.stdout.splitlines():
        if line.startswith("FAIL"):
            assert line.split()[2] in failing
    cex = next(c for c in data["checks"] if c["id"] == "seed.terminal.lyapunov_decrease")
    assert cex["counterexample"]["x"] and cex["margin"] < 0
    # a CI log shows the counterexample under its row, in the config's state names
    lines = r.stdout.splitlines()
    row = next(i for i, ln in enumerate(lines) if "seed.terminal.lyapunov_decrease" in ln)
    x = cex["counterexample"]["x"]
    assert lines[row + 1].startswith("    counterexample: x: [x1 = ")
    assert f"x1 = {x[0]:.4g}, x2 = {x[1]:.4g}]" in lines[row + 1]


BAD_CONFIGS = [
    ("not toml", "this is = = not toml", "not valid TOML"),
    ("no subsystem", "[analysis]\nname='x'\n", "subsystem"),
    ("non-square A", "[[subsystem]]\nname='s'\nA=[[1,2]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\nN=3\n",
     "must be square"),
    ("wrong B rows", "[[subsystem]]\nname='s'\nA=[[1]]\nB=[[1],[2]]\nQ=[[1]]\nR=[[1]]\nN=3\n", "B"),
    ("R not PD", "[[subsystem]]\nname='s'\nA=[[1]]\nB=[[1]]\nQ=[[1]]\nR=[[0]]\nN=3\n",
     "positive definite"),
    ("bad horizon", "[[subsystem]]\nname='s'\nA=[[1]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\nN=0\n", "N"),
    ("nan in Q", "[[subsystem]]\nname='s'\nA=[[1]]\nB=[[1]]\nQ=[[nan]]\nR=[[1]]\nN=3\n", "NaN"),
    ("bounds swapped", "[[subsystem]]\nname='s'\nA=[[1]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\nN=3\n"
     "x_lower=[1]\nx_upper=[-1]\n", "lower bound exceeds"),
    ("unknown model", "[analysis]\nmodel='plane'\n[[subsystem]]\nname='s'\n", "unknown model"),
    ("unknown terminal cost", "[[subsystem]]\nname='s'\nA=[[0.5]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\n"
     "N=3\nterminal_cost=['magic']\n", "terminal_cost"),
    ("duplicate names", "[[subsystem]]\nname='s'\nA=[[0.5]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\nN=3\n"
     "[[subsystem]]\nname='s'\nA=[[0.5]]\nB=[[1]]\nQ=[[1]]\nR=[[1]]\nN=3\n", "duplicate"),
    ("missing dynamics", "[[subsystem]]\nname='s'\nQ=[[1]]\nR=[[1]]\nN=3\n", "give A and B"),
]


@pytest.mark.parametrize("case,text,message", BAD_CONFIGS, ids=[c[0] for c in BAD_CONFIGS])
def test_malformed_config_is_rejected_with_file_and_field(tmp_path, capsys, case, text, message):
    from reports.config import ConfigError, load_config

    f = tmp_path / "design.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert str(f) in str(exc.value) and message in str(exc.value)
    code, _, err = cli(capsys, "check", str(f))
    assert code == 2 and "error:" in err and "Traceback" not in err


def test_sets_command_writes_minimal_sets(tmp_path):
    r = run("sets", str(DI), "--json", str(tmp_path / "s.json"))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "s.json").read_text())
    sets = data["subsystems"]["double_integrator"]["sets"]
    assert [s["name"] for s in sets] == ["terminal_set", "feasible_set"]
    assert all(len(s["A"]) == len(s["b"]) > 0 for s in sets)
    feasible = sets[1]
    assert feasible["volume"] > 0 and feasible["volume_method"] == "halfspaces"
    assert 0 <= feasible["volume_error"] < 1e-6 * feasible["volume"]
    assert "volume of K_" in r.stderr + r.stdout


def test_sets_command_without_json_prints_the_summary_and_writes_nothing(tmp_path):
    cfg = tmp_path / "carts.toml"
    cfg.write_text(DI.read_text().replace('name = "double_integrator"',
                                          'name = "double_integrator"\nstate_units = ["m", "m/s"]'))
    r = run("sets", str(cfg), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "computed exactly" in r.stderr and "facets per step" in r.stderr
    assert "; in m·m/s" in r.stderr   # the volume's units, from the config's state units
    assert sorted(p.name for p in tmp_path.iterdir()) == ["carts.toml"]


# --------------------------------------------------------------------------------------------
# The command line and files (issue 12): every bad input is exit 2 with a one-line message and
# no traceback, found before any analysis; outputs of a run replace the old pair together.

DI_TEXT = DI.read_text()


def design(tmp_path, old=None, new=None, name="design.toml"):
    f = tmp_path / name
    f.write_text(DI_TEXT if old is None else DI_TEXT.replace(old, new, 1))
    return f


def refused(capsys, *args, words=()):
    code, out, err = cli(capsys, *args)
    assert code == 2, (code, out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "analysing" not in err and out == ""          # refused before any analysis
    for w in words:
        assert w in err, (w, err)
    return err


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BAD_CONFIG_EDITS = [
    ("x_lowr", "x_lower", "x_lowr", ["unknown key 'x_lowr'", "did you mean 'x_lower'"]),
    ("x_uper", "x_upper", "x_uper", ["unknown key 'x_uper'", "did you mean 'x_upper'"]),
    ("campain", "[campaign]", "[campain]", ["unknown table 'campain'", "did you mean 'campaign'"]),
    ("Ts nan", "N = 5", "N = 5\nTs = nan", ["key 'Ts'", "finite"]),
    ("bound 1e308", "x_upper = [5, 5]", "x_upper = [1e308, 5]", ["key 'x_upper'", "write inf"]),
    ("bound -1e308", "x_lower = [-5, -5]", "x_lower = [-1e308, -5]", ["key 'x_lower'"]),
    ("Q 1e308", "Q = [[1, 0], [0, 1]]", "Q = [[1e308, 0], [0, 1]]", ["key 'Q'", "1e+308"]),
    ("samples 1e9", "samples = 500", "samples = 1e9", ["key 'samples'"]),
    ("N 10000", "N = 5", "N = 10000", ["key 'N'"]),
    ("N 1e9", "N = 5", "N = 1000000000", ["key 'N'"]),
    ("X without the origin", "x_lower = [-5, -5]", "x_lower = [1, -5]",
     ["state constraint set X does not contain the origin"]),
    ("empty U", "u_lower = [-1]\nu_upper = [1]", "U_A = [[1], [-1]]\nU_b = [-1, -1]",
     ["U", "empty"]),
]


@pytest.mark.parametrize("case,old,new,words", BAD_CONFIG_EDITS, ids=[c[0] for c in BAD_CONFIG_EDITS])
@pytest.mark.parametrize("command", ["check", "sets"])
def test_bad_config_values_are_exit_2(tmp_path, capsys, command, case, old, new, words):
    f = design(tmp_path, old, new)
    extra = ["--json", tmp_path / "s.json"] if command == "sets" else []
    refused(capsys, command, f, *extra, words=[str(f), *words])
    assert not (tmp_path / "s.json").exists()


@pytest.mark.parametrize("content,words", [
    (b"\x00\x01binary\x02", ["binary file"]),
    ("[analysis]\nname = 'caf\xe9'\n".encode("latin-1"), ["not UTF-8"]),
])
def test_binary_or_non_utf8_config_is_exit_2(tmp_path, capsys, content, words):
    f = tmp_path / "design.toml"
    f.write_bytes(content)
    refused(capsys, "check", f, words=words)


def test_a_directory_as_config_is_exit_2(tmp_path, capsys):
    refused(capsys, "report", tmp_path, "--out", tmp_path / "r.pdf", words=["is a directory"])


@pytest.mark.parametrize("args,words", [
    (["--out", "{tmp}/missing/report.pdf"], ["does not exist"]),
    (["--out", "{tmp}"], ["is a directory"]),
    (["--out", "{tmp}/r.json"], ["must end in .pdf"]),
    (["--seed", "-1"], ["--seed", "between 0 and"]),
    (["--seed", "x"], ["--seed must be an integer"]),
    (["--workers", "0"], ["--workers"]),
    (["--samples", "1e9"], ["--samples", "between 1 and"]),
    (["--steps", "0"], ["--steps"]),
    (["--scheduler", "not an address"], ["not an address of the form tcp://host:port"]),
    (["--scheduler", "udp://127.0.0.1:8786"], ["unsupported protocol"]),
    (["--scheduler", "tcp://127.0.0.1:{port}"], ["cannot connect"]),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], ["not allowed with"]),
    (["--sample", "5"], ["unrecognized arguments: --sample"]),   # no silent abbreviations
])
def test_bad_options_are_exit_2_before_any_analysis(tmp_path, capsys, args, words):
    args = [a.format(tmp=tmp_path, port=_free_port()) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "report.pdf")]
    refused(capsys, "report", design(tmp_path), "--quick", *args, words=words)
    assert not list(tmp_path.glob("*.pdf")) and not list(tmp_path.glob(".*"))


def test_the_json_beside_the_pdf_must_not_be_a_directory(tmp_path, capsys):
    (tmp_path / "report.json").mkdir()
    refused(capsys, "report", design(tmp_path), "--out", tmp_path / "report.pdf", words=["report.json"])


def test_check_refuses_to_write_its_json_over_the_config(tmp_path, capsys):
    f = design(tmp_path)
    refused(capsys, "check", f, "--json", f, words=["is the input file"])


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_output_directory_is_exit_2(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        refused(capsys, "report", design(tmp_path), "--out", ro / "report.pdf", words=["not writable"])
    finally:
        ro.chmod(0o755)


def test_a_memory_estimate_above_the_limit_is_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MPCVERIFY_MEMORY_LIMIT", "0.01")
    refused(capsys, "check", design(tmp_path), "--samples", "1000000", words=["would need about"])


def test_usage_errors_and_version(capsys):
    from reports.cli import main

    assert main([]) == 2
    assert cli(capsys, "frobnicate")[0] == 2
    capsys.readouterr()
    assert main(["--version"]) == 0 and capsys.readouterr().out.startswith("mpcverify ")


QUICK = ["--quick", "--samples", "12", "--steps", "8"]


@pytest.fixture(scope="module")
def old_pair(tmp_path_factory):
    """A report of a failing design (seed terminal cost): the pair later runs must keep."""
    from reports.cli import main

    d = tmp_path_factory.mktemp("out")
    f = d / "faulty.toml"
    f.write_text(DI_TEXT.replace('terminal_cost = ["textbook"]', 'terminal_cost = ["seed"]'))
    old = os.umask(0o027)
    try:
        code = main(["report", str(f), *QUICK, "--out", str(d / "report.pdf")])
    finally:
        os.umask(old)
    return d, f, code


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.suffix in (".pdf", ".json")}


def test_report_exits_by_its_verdict_and_writes_a_consistent_pair(old_pair):
    from pypdf import PdfReader

    from reports.output import verify_report_pair

    d, _, code = old_pair
    assert code == 1                                            # FAIL -> 1, like check
    run_id = verify_report_pair(d / "report.pdf", d / "report.json")
    assert PdfReader(d / "report.pdf").metadata["/Subject"] == f"mpcverify run {run_id}"
    assert sorted(p.name for p in d.iterdir()) == ["faulty.toml", "report.json", "report.pdf"]
    for p in ("report.pdf", "report.json"):                     # umask 027, not 0600
        assert (d / p).stat().st_mode & 0o777 == 0o640


def test_report_json_round_trips_through_load_json(old_pair):
    from mpcverify.results import CheckResult, load_json

    d, _, _ = old_pair
    data = json.loads((d / "report.json").read_text())
    res = load_json(d / "report.json")
    assert res.run_id == data["run_id"] and res.verdict == data["verdict"] == "fail"
    assert res.counts == data["counts"] and sum(res.counts.values()) == len(data["checks"])
    assert all(isinstance(c, CheckResult) for c in res.checks)
    assert [{**c.to_dict(), **a} for c, a in zip(res.checks, res.annotations)] == data["checks"]
    assert {a["section"] for a in res.annotations} >= {"sets", "campaigns"}
    keys = [(c["subsystem"], c["id"]) for c in data["checks"]]
    assert len(keys) == len(set(keys))                          # each check once
    assert all("checks" not in sec for sec in data["sections"].values())
    assert res.to_dict() == data                                # what is read is what was written


def test_a_failure_between_the_two_renames_keeps_the_old_pair(old_pair, capsys, monkeypatch):
    import reports.output as output

    d, f, _ = old_pair
    before = _snapshot(d)
    real = os.replace

    def replace(src, dst):
        if str(dst).endswith("report.pdf") and str(src).endswith(".tmp"):
            raise OSError(28, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", replace)
    code, out, err = cli(capsys, "report", f, *QUICK, "--out", d / "report.pdf")
    monkeypatch.undo()
    assert code == 2 and "No space left on device" in err and "Traceback" not in err
    assert "overall:" not in out                                # no verdict without its files
    assert _snapshot(d) == before
    assert sorted(p.name for p in d.iterdir()) == ["faulty.toml", "report.json", "report.pdf"]


KILL_BETWEEN_RENAMES = """
import os, signal, sys
real = os.replace
def replace(src, dst):
    if str(dst).endswith("report.pdf") and str(src).endswith(".tmp"):
        os.kill(os.getpid(), signal.SIGKILL)
    return real(src, dst)
os.replace = replace
from reports.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_run_killed_while_it_writes_leaves_the_old_pair(old_pair, capsys):
    from reports.output import OutputLock, verify_report_pair

    d, f, _ = old_pair
    before = _snapshot(d)
    old_id = verify_report_pair(d / "report.pdf", d / "report.json")
    r = subprocess.run([sys.executable, "-c", KILL_BETWEEN_RENAMES, "report", str(f), *QUICK,
                        "--out", str(d / "report.pdf")], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == -9, r.stderr
    assert (d / ".report.json.commit").exists()                 # the journal of the cut commit
    with OutputLock(d / "report.pdf", [d / "report.json"]):     # what any next run does first
        pass
    assert _snapshot(d) == before
    assert verify_report_pair(d / "report.pdf", d / "report.json") == old_id
    assert sorted(p.name for p in d.iterdir()) == ["faulty.toml", "report.json", "report.pdf"]


def test_a_second_run_on_the_same_output_is_refused(old_pair, capsys):
    from reports.output import OutputLock

    d, f, _ = old_pair
    before = _snapshot(d)
    with OutputLock(d / "report.pdf", [d / "report.json"]):
        err = refused(capsys, "report", f, *QUICK, "--out", d / "report.pdf")
    assert "another mpcverify run" in err and str(os.getpid()) in err
    assert _snapshot(d) == before


def test_ctrl_c_is_interrupted_130_never_a_verdict(tmp_path):
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "reports.cli", "report", str(DI), "--out",
                          str(tmp_path / "report.pdf"), "--samples", "20000", "--workers", "2"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    for line in p.stderr:                                       # wait until the analysis runs
        if "feasible set" in line:
            break
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().endswith("mpcverify: interrupted") and "Traceback" not in err
    assert "overall" not in out
    assert list(tmp_path.iterdir()) == []                       # no output, no temp, no lock


def test_an_interrupt_a_solver_swallowed_is_raised_again():
    import signal

    from mpcverify.runtime import interruptible

    def solver_that_swallows():
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        except KeyboardInterrupt:
            return "NonIpopt_Exception_Thrown"
        return "Solve_Succeeded"

    with pytest.raises(KeyboardInterrupt):
        with interruptible():
            assert solver_that_swallows() == "NonIpopt_Exception_Thrown"
    with interruptible():                                      # no signal: nothing raised
        pass


def test_progress_lines_without_a_terminal():
    import io
    import time

    from mpcverify.runtime import Heartbeat, set_status

    buf = io.StringIO()
    with Heartbeat(buf, interval=0.2):
        set_status("campaign x/seed: 3/8 chunks")
        time.sleep(0.7)
    lines = buf.getvalue().splitlines()
    assert lines and all("campaign x/seed: 3/8 chunks" in ln for ln in lines)


def test_check_failures_only_and_wrote_lines(tmp_path, capsys):
    f = design(tmp_path, 'terminal_cost = ["textbook"]', 'terminal_cost = ["seed"]')
    code, out, err = cli(capsys, "check", f, *QUICK, "--failures-only", "--json", tmp_path / "c.json")
    assert code == 1 and f"wrote {tmp_path / 'c.json'}" in out
    rows = [ln for ln in out.splitlines() if ln.startswith(("PASS", "FAIL", "INCONCLUSIVE"))]
    assert rows and all(not r.startswith("PASS") for r in rows)
    assert "passing checks not shown" in out and "overall: FAIL" in out


def test_a_continuous_time_A_entered_as_discrete_is_exit_2(tmp_path, capsys):
    f = tmp_path / "motor.toml"
    f.write_text("[[subsystem]]\nname = 'motor'\nA = [[0, 1], [0, -10]]\nB = [[0], [50]]\n"
                 "x_lower = [-3, -100]\nx_upper = [3, 100]\nu_lower = [-12]\nu_upper = [12]\n"
                 "Q = [[1, 0], [0, 0.01]]\nR = [[0.1]]\nN = 10\n")
    code, out, err = cli(capsys, "check", f, *QUICK)
    assert code == 2 and "Traceback" not in err and "overall" not in out
    assert err.strip().splitlines()[-1].startswith("mpcverify: error: the MPC's QP cannot be set up")
    assert "continuous-time" in err


def test_a_crash_while_the_pdf_is_written_is_exit_3_and_leaves_no_file(old_pair, capsys, monkeypatch):
    import reports.pdf

    d, f, _ = old_pair
    before = _snapshot(d)

    def broken(res, path, run_id=None):
        path.write_bytes(b"%PDF-1.4 half a page")
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(reports.pdf, "write_pdf", broken)
    code, out, err = cli(capsys, "report", f, *QUICK, "--out", d / "report.pdf")
    assert code == 3 and "internal error: RuntimeError: renderer crashed" in err
    assert "--debug" in err and "Traceback" not in err and "overall" not in out
    assert _snapshot(d) == before
    assert sorted(p.name for p in d.iterdir()) == ["faulty.toml", "report.json", "report.pdf"]


def test_ctrl_c_during_an_nmpc_solve_is_an_interrupt_not_an_infeasible_step():
    import signal
    import threading

    import numpy as np

    from controllers.nmpc import NonlinearMPC
    from controllers.quadcopter import Quadcopter

    nm = NonlinearMPC(Quadcopter(), N=20)
    x = np.zeros(12)
    x[9] = 1.0
    statuses = []
    timer = threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        for _ in range(2000):                  # solves take most of the time: the signal lands
            statuses.append(nm.solve(x).status)  # inside one, where CasADi swallows it
            nm.reset()
    timer.cancel()
    assert statuses and all(s not in ("NonIpopt_Exception_Thrown", "User_Requested_Stop")
                            for s in statuses)
