"""The ``mpcverify`` command line.

    mpcverify report [CONFIG] [--out report.pdf] [--quick] [--samples N] [--steps N] [--seed N]
                     [--workers N | --scheduler ADDR] [--failures-only] [--debug]
    mpcverify check  [CONFIG] [--json FILE] [same options]
    mpcverify sets   CONFIG --json FILE
    mpcverify --version

Without CONFIG the built-in quadcopter case (the seed report's design) is analysed.

Exit codes (``report`` and ``check`` alike)::

    0    every check passes
    1    the design is not verified: a check fails or is inconclusive (the last line says which)
    2    usage or input error: options, config file, output path, scheduler (nothing analysed)
    3    internal error (a bug or a solver failure; rerun with --debug for the traceback)
    130  interrupted (Ctrl-C); 143 terminated (SIGTERM) — never a verdict

Everything the run needs is checked before any analysis: the config (every key known, every
value and size, a memory estimate), the seed, the worker count, the scheduler's address and
that it answers, the output paths (directory exists and is writable, ``--out`` ends in
``.pdf``, the JSON is never the PDF). Errors are one line on stderr; ``--debug`` (or
``MPCVERIFY_DEBUG=1``) adds the traceback. The outputs of a run replace the previous ones
together (``reports.output``), tagged with one run id; a second run on the same output is
refused while the first holds it. Progress: a bar on a terminal, a line every few seconds
otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import sys
import traceback
from pathlib import Path

EXIT_PASS, EXIT_FAIL, EXIT_USAGE, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 3, 130, 143
EXIT = {"pass": EXIT_PASS, "fail": EXIT_FAIL, "inconclusive": EXIT_FAIL, None: EXIT_PASS}
MAX_WORKERS = 256
SCHEDULER_TIMEOUT_S = 3.0


class UsageError(Exception):
    """A command-line value that cannot be used (exit 2)."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that outputs and locks are cleaned up."""


def version() -> str:
    try:
        from importlib.metadata import version as _v

        return _v("mpcverify")
    except Exception:  # noqa: BLE001 - not installed: the source tree's version
        import polyset

        return polyset.__version__


# --------------------------------------------------------------------------- options

def _int_option(name: str, minimum: int, maximum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            try:
                f = float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
            if not f.is_integer():
                raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
            value = int(f)
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"{name} must be between {minimum} and {maximum}, "
                                             f"got {text}")
        return value

    return parse


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (exit 2), pointing at ``--help``."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"mpcverify: error: {message} (see '{self.prog} --help')\n")


def _parser() -> argparse.ArgumentParser:
    from .config import MAX_SAMPLES, MAX_STEPS

    p = _Parser(
        prog="mpcverify",
        description="Compute invariant and feasible sets of an MPC design, check its terminal "
                    "ingredients, run closed-loop campaigns, and report what holds and what "
                    "does not (with counterexamples).",
        formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False,
        epilog="Without CONFIG the built-in quadcopter case is used; examples/ holds configs.\n"
               "Exit codes: 0 all checks pass, 1 a check fails or is inconclusive, 2 usage or "
               "input error,\n3 internal error, 130 interrupted.")
    p.add_argument("--version", action="version", version=f"mpcverify {version()}")
    sub = p.add_subparsers(dest="command", metavar="{report,check,sets}")

    def common(sp, analysis=True):
        sp.add_argument("--debug", action="store_true", help="print the traceback of an error")
        if not analysis:
            return
        sp.add_argument("config", nargs="?", help="TOML design file (default: built-in quadcopter)")
        sp.add_argument("--quick", action="store_true", help="small campaigns (quick_samples)")
        sp.add_argument("--samples", type=_int_option("--samples", 1, MAX_SAMPLES), default=None,
                        help="start states per campaign (overrides the config)")
        sp.add_argument("--steps", type=_int_option("--steps", 1, MAX_STEPS), default=None,
                        help="closed-loop steps per trajectory (overrides the config)")
        sp.add_argument("--seed", type=_int_option("--seed", 0, 2**32 - 1), default=None,
                        help="seed of the sampled start states (>= 0)")
        sp.add_argument("--failures-only", action="store_true",
                        help="list only the checks that fail or are inconclusive")
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--workers", type=_int_option("--workers", 1, MAX_WORKERS), default=1,
                       help="local processes for campaigns (one pool for the run)")
        g.add_argument("--scheduler", default=None,
                       help="dask scheduler address for campaigns, e.g. tcp://host:8786")

    r = sub.add_parser("report", allow_abbrev=False, help="full analysis -> PDF + JSON; exits by the verdict")
    common(r)
    r.add_argument("--out", default="report.pdf",
                   help="PDF path, ending in .pdf (the JSON is written beside it: report.json)")
    c = sub.add_parser("check", allow_abbrev=False, help="certificates and campaigns -> table + exit code")
    common(c)
    c.add_argument("--json", default=None, help="write all results as JSON")
    s = sub.add_parser("sets", allow_abbrev=False, help="terminal and feasible sets -> summary (+ JSON)")
    s.add_argument("config", help="TOML design file")
    s.add_argument("--json", default=None, help="write the sets (H-representations) as JSON")
    common(s, analysis=False)
    return p


def parse_scheduler(address: str) -> tuple[str, str, int]:
    """``(address, host, port)`` of ``tcp://host:port``, ``tls://host:port`` or ``host:port``."""
    text = address.strip()
    scheme = "tcp"
    if "://" in text:
        scheme, text = text.split("://", 1)
        if scheme not in ("tcp", "tls"):
            raise UsageError(f"--scheduler {address}: unsupported protocol {scheme!r} "
                             "(use tcp://host:port or tls://host:port)")
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise UsageError(f"--scheduler {address}: not an address of the form tcp://host:port "
                         "(e.g. tcp://127.0.0.1:8786)")
    return f"{scheme}://{text}", host, int(port_text)


def check_scheduler(address: str) -> str:
    """The normalized address if a TCP connection to it opens within a few seconds."""
    addr, host, port = parse_scheduler(address)
    try:
        with socket.create_connection((host, port), timeout=SCHEDULER_TIMEOUT_S):
            pass
    except socket.gaierror as exc:
        raise UsageError(f"--scheduler {address}: unknown host {host!r} ({exc.strerror})") from None
    except TimeoutError:
        raise UsageError(f"--scheduler {address}: no answer within {SCHEDULER_TIMEOUT_S:g} s") from None
    except OSError as exc:
        raise UsageError(f"--scheduler {address}: cannot connect ({exc.strerror or exc})") from None
    return addr


# --------------------------------------------------------------------------- output

def _value_text(value, names=None) -> str:
    """A counterexample entry on one line: numbers to 4 significant digits, a vector with its
    names when it has one per entry."""
    import numpy as np

    if isinstance(value, bool) or value is None or isinstance(value, str):
        return str(value)
    if isinstance(value, (int, float, np.number)):
        return f"{float(value):.4g}" if not float(value).is_integer() else str(int(value))
    try:
        arr = np.asarray(value, float).ravel()
    except (TypeError, ValueError):
        return str(value)
    if names is not None and len(names) == arr.size:
        return "[" + ", ".join(f"{n} = {a:.4g}" for n, a in zip(names, arr)) + "]"
    return "[" + ", ".join(f"{a:.4g}" for a in arr[:12]) + (", …" if arr.size > 12 else "") + "]"


_STATE_KEYS = ("x", "x0", "x_next", "initial_state", "state", "next_state")
_INPUT_KEYS = ("u", "input")


def _why_line(check, notes: dict, width: int = 220) -> str:
    """Under a failing or inconclusive row: its counterexample (in the config's state and
    input names), else the reason it is inconclusive."""
    cex = check.counterexample
    if not cex:
        reason = check.details.get("reason") if isinstance(check.details, dict) else None
        return f"    why: {reason}"[:width] if reason else ""
    parts = []
    for k, v in cex.items():
        if k in ("check", "confirmed", "replayed", "trajectory") or v is True:
            continue
        names = (notes.get("state_names") if k in _STATE_KEYS else
                 notes.get("input_names") if k in _INPUT_KEYS else None)
        parts.append(f"{k}: {_value_text(v, names)}")
    text = "    counterexample: " + "; ".join(parts)
    return text if len(text) <= width else text[: width - 1] + "…"


def _table(checks, annotations=None) -> str:
    """The verdict table; under each failing or inconclusive row, its counterexample or why."""
    order = {"fail": 0, "inconclusive": 1, "pass": 2}
    notes = dict(annotations or {})
    lines = [f"{'verdict':<13} {'subsystem':<11} {'check':<48} {'margin':>11} {'tol':>8}"]
    for c in sorted(checks, key=lambda c: (order[c.verdict], c.subsystem, c.id)):
        lines.append(f"{c.verdict.upper():<13} {c.subsystem:<11} {c.id:<48} {c.margin:>11.4g} "
                     f"{c.tolerance:>8.1e}")
        if c.verdict != "pass":
            why = _why_line(c, notes.get((c.subsystem, c.id), {}))
            if why:
                lines.append(why)
    return "\n".join(lines)


def _summary(results, seconds: float) -> str:
    n = results.counts
    return (f"overall: {results.verdict.upper()}  ({n['pass']} pass, {n['fail']} fail, "
            f"{n['inconclusive']} inconclusive; {seconds:.1f} s)")


def _forget_interrupt() -> None:
    """Clear CPython's "unhandled KeyboardInterrupt" flag. An interrupt that lands in code run
    by ``exec`` of a string (dataclasses and namedtuples do that while a module imports) sets
    it although we handle the interrupt, and the interpreter would then end by SIGINT instead
    of exiting 130; evaluating any string through ``exec`` resets it."""
    exec("None")


def _err(msg: str) -> None:
    print(f"mpcverify: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- main

def main(argv=None) -> int:
    """Run the command line; returns the exit code (see module docstring)."""
    try:
        parser = _parser()
        args = parser.parse_args(argv)
    except SystemExit as exc:   # argparse: --help/--version (0) or a usage error (2, message printed)
        return int(exc.code or 0)
    except KeyboardInterrupt:
        _forget_interrupt()
        _err("interrupted")
        return EXIT_INTERRUPTED
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    debug = args.debug or os.environ.get("MPCVERIFY_DEBUG") == "1"
    previous_term = _install_sigterm()
    try:
        return _run(args)
    except KeyboardInterrupt:
        _forget_interrupt()
        _maybe_traceback(debug)
        _err("interrupted")
        return EXIT_INTERRUPTED
    except Terminated:
        _err("terminated")
        return EXIT_TERMINATED
    except BaseException as exc:  # noqa: BLE001 - every error becomes one line and an exit code
        if isinstance(exc, SystemExit):
            raise
        code, text = _classify(exc)
        _maybe_traceback(debug)
        _err(text + ("" if debug or code != EXIT_INTERNAL else " (rerun with --debug for the traceback)"))
        return code
    finally:
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)


def _maybe_traceback(debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)


def _classify(exc: BaseException) -> tuple[int, str]:
    """Exit code and message: input errors 2, everything unforeseen 3."""
    from mpcverify.errors import MpcVerifyError
    from polyset.errors import (
        EmptySetError,
        InvalidInputError,
        NumericalError,
        SolverError,
        UnboundedSetError,
    )

    if isinstance(exc, UsageError | InvalidInputError):
        return EXIT_USAGE, f"error: {exc}"
    if isinstance(exc, EmptySetError | UnboundedSetError | MpcVerifyError):
        return EXIT_USAGE, f"error: {type(exc).__name__}: {exc}"
    if isinstance(exc, OSError) and not isinstance(exc, SolverError | NumericalError):
        where = f"{exc.filename}: " if exc.filename else ""
        return EXIT_USAGE, f"error: {where}{exc.strerror or exc}"
    return EXIT_INTERNAL, f"internal error: {type(exc).__name__}: {exc}"


def _install_sigterm():
    if threading_main():
        def on_term(signum, frame):
            raise Terminated

        return signal.signal(signal.SIGTERM, on_term)
    return None


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _load(args):
    from .config import check_sizes, load_config

    cfg = load_config(args.config)
    if getattr(args, "samples", None) is not None:
        cfg.samples = cfg.quick_samples = args.samples
    if getattr(args, "steps", None) is not None:
        cfg.steps = args.steps
    if hasattr(args, "samples"):
        check_sizes(cfg, cfg.quick_samples if args.quick else cfg.samples, cfg.steps)
    return cfg


def _run(args) -> int:
    from .output import OutputLock, check_output_path, new_run_id

    config_path = args.config
    cfg = _load(args)
    for spec in cfg.subsystems:
        _require_origin(cfg, spec)
    if args.command == "report":
        pdf = check_output_path(args.out, option="--out", suffix=".pdf", inputs=[config_path])
        js = check_output_path(pdf.with_suffix(".json"), option="--out (its JSON)", inputs=[config_path])
        outputs = [pdf, js]
    elif args.json is not None:
        outputs = [check_output_path(args.json, option="--json", inputs=[config_path])]
    else:
        outputs = []
    scheduler = None
    if getattr(args, "scheduler", None) is not None:
        scheduler = check_scheduler(args.scheduler)
    from mpcverify.runtime import worker_pool

    run_id = new_run_id()
    workers = getattr(args, "workers", 1) if scheduler is None else 1
    # the pool before the lock (workers must not inherit its descriptor) and before any thread
    with worker_pool(workers), (OutputLock(outputs[0], outputs[1:]) if outputs
                                else contextlib.nullcontext()):
        if args.command == "sets":
            return _sets(cfg, outputs[0] if outputs else None, run_id)
        return _analyse(args, cfg, outputs, scheduler, run_id)


def _log(msg: str) -> None:
    from mpcverify.runtime import set_status

    print(msg, file=sys.stderr, flush=True)
    set_status(msg.strip(), printed=True)


def _analyse(args, cfg, outputs, scheduler, run_id) -> int:
    from mpcverify.runtime import Heartbeat

    from .analysis import results_document, run_analysis

    mode = "quick" if args.quick else "full"
    _log(f"mpcverify: analysing {cfg.name} ({mode} mode, run {run_id})")
    with contextlib.ExitStack() as stack:
        if not sys.stderr.isatty():
            stack.enter_context(Heartbeat(sys.stderr))
        client = None
        if scheduler is not None:
            from dask.distributed import Client

            try:
                client = stack.enter_context(Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S * 3:g}s"))
            except OSError as exc:
                raise UsageError(f"--scheduler {scheduler}: the dask scheduler did not answer "
                                 f"({exc})") from None
        res = run_analysis(cfg, quick=args.quick, seed=args.seed, workers=args.workers,
                           scheduler=client, progress=True, log=_log,
                           samples=getattr(args, "samples", None))  # every campaign, all sections
    seconds = float(res.meta.seconds)
    if args.command == "report":
        results = _write_report(res, outputs, run_id, results_document)
    else:
        results = results_document(res, run_id)
        if outputs:
            _write_documents({outputs[0]: results}, run_id)
    shown = results.failures() if args.failures_only else results.checks
    print(_table(shown, {(c.subsystem, c.id): a for c, a in zip(results.checks,
                                                                results.annotations)}))
    if args.failures_only:
        print(f"({results.counts['pass']} passing checks not shown)")
    print(f"\n{_summary(results, seconds)}")
    return EXIT[results.verdict]


def _write_documents(docs: dict, run_id: str, extra=None) -> None:
    from mpcverify.results import results_text

    from .output import OutputSet

    targets = list(docs) + ([] if extra is None else [extra[0]])
    with OutputSet(targets, run_id) as out:
        if extra is not None:
            extra[1](out.temp(extra[0]))
        for path, doc in docs.items():
            out.temp(path).write_text(results_text(doc(out) if callable(doc) else doc))
    for t in targets[::-1]:
        print(f"wrote {t}", flush=True)


def _write_report(res, outputs, run_id, results_document):
    """Write the PDF and the JSON of the run together; returns the JSON's :class:`Results`."""
    import hashlib

    from mpcverify.results import Results

    from .pdf import write_pdf

    pdf, js = outputs
    written = {}

    def document(out):
        base = results_document(res, run_id)
        digest = hashlib.sha256(out.temp(pdf).read_bytes()).hexdigest()
        meta = {**base.meta, "run_id": run_id, "outputs": {"pdf": {"file": pdf.name, "sha256": digest}}}
        written["doc"] = Results(base.checks, meta, base.sections, run_id, base.annotations)
        return written["doc"]

    _write_documents({js: document}, run_id, extra=(pdf, lambda tmp: write_pdf(res, tmp, run_id)))
    return written["doc"]


def _sets(cfg, path: Path | None, run_id: str) -> int:
    """O∞ and X_N of every subsystem: a summary on stderr, the sets as JSON in ``path``."""
    from mpcverify.lqr import lqr
    from mpcverify.results import Results
    from mpcverify.sets import controllable_set, lqr_terminal_set
    from polyset import volume
    from polyset.errors import PolysetError

    subsystems = {}
    for spec in cfg.subsystems:
        s = spec.system
        K, _ = lqr(s.A, s.B, spec.Q, spec.R)
        term = lqr_terminal_set(s, K)
        feas = controllable_set(s, term.set, spec.N)
        _log(f"{spec.name}: O_inf {term.set.n_constraints} facets; K_{feas.iterations} "
             f"{feas.set.n_constraints} facets: {feas.details['returned']}"
             + ("" if feas.converged else f" ({feas.details.get('reason')})"))
        _log(f"{spec.name}: facets per step {feas.details['facets']}")
        try:
            vol = volume(feas.set)
            units = "·".join(spec.state_units) if all(spec.state_units or ("",)) else ""
            _log(f"{spec.name}: volume of K_{feas.iterations} {vol.describe()}"
                 + (f"; in {units}" if units else ""))
            measured = {"volume": vol.value, "volume_error": vol.error, "volume_method": vol.method}
        except PolysetError as exc:  # say why; never print a number that was not computed
            _log(f"{spec.name}: volume of K_{feas.iterations} not computed "
                 f"({type(exc).__name__}: {exc})")
            measured = {"volume": None, "volume_note": f"{type(exc).__name__}: {exc}"}
        subsystems[spec.name] = {"A": s.A.tolist(), "B": s.B.tolist(), "sets": [
            term.to_dict() | {"name": "terminal_set"},
            feas.to_dict() | {"name": "feasible_set", "horizon": spec.N} | measured]}
    meta = {"name": cfg.name, "config": cfg.path, "command": "sets"}
    if path is not None:
        _write_documents({path: Results((), meta, {"subsystems": subsystems}, run_id)}, run_id)
    return EXIT_PASS


def _require_origin(cfg, spec) -> None:
    """The sets are built around the equilibrium x = 0, u = 0: X and U must contain it."""
    import numpy as np

    from .config import ConfigError

    s = spec.system
    for letter, S, dim in (("X", s.X, s.n), ("U", s.U, s.m)):
        what = "state" if letter == "X" else "input"
        if S.is_empty:
            raise ConfigError(cfg.path, f"subsystem {spec.name!r}", None,
                              f"the {what} constraint set {letter} is empty")
        if not S.contains(np.zeros(dim)):
            raise ConfigError(cfg.path, f"subsystem {spec.name!r}", None,
                              f"the {what} constraint set {letter} does not contain the origin, the "
                              "equilibrium the terminal and feasible sets are built around")


if __name__ == "__main__":
    sys.exit(main())
