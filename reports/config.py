"""Configuration files (TOML) describing a design, validated before anything runs.

Schema (every error names the file, the field and what is wrong)::

    [analysis]   name (str), model ("quadcopter" or absent), seed (int)
    [campaign]   samples (int > 0), steps (int > 0), quick_samples (int > 0)
    [[subsystem]]
      name          str, unique
      A, B          discrete matrices   | or  Ac, Bc, Ts  (zero-order hold)
                    (absent with model = "quadcopter": from the linearized model)
      x_lower/x_upper, u_lower/u_upper   bounds (±inf allowed)  | or  X_A, X_b, U_A, U_b
      Q, R          weights (R positive definite)
      N             horizon (int >= 1)
      terminal_cost list of "seed" (P_f = Q, as the report states) / "textbook" (DARE P)
      start_states  list of states that must lie in the feasible set X_N
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpcverify.system import LinearSystem
from polyset import Polytope

BUILTIN = Path(__file__).parent / "builtin" / "quadcopter.toml"


class ConfigError(ValueError):
    """A malformed configuration file; the message names the file and the field."""


@dataclass
class SubsystemSpec:
    name: str
    system: LinearSystem
    Q: np.ndarray
    R: np.ndarray
    N: int
    terminal_costs: list
    start_states: np.ndarray


@dataclass
class AnalysisConfig:
    path: str
    name: str
    model: str | None
    seed: int
    samples: int
    steps: int
    quick_samples: int
    subsystems: list = field(default_factory=list)
    raw: dict = field(default_factory=dict)


def _err(path, fieldname, msg):
    return ConfigError(f"{path}: field '{fieldname}': {msg}")


def _matrix(path, where, value, rows=None, cols=None):
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _err(path, where, "must be a matrix of numbers (list of lists)") from None
    if M.ndim == 1 and cols == 1 and rows is not None and M.size == rows:
        M = M.reshape(rows, 1)
    if M.ndim != 2:
        raise _err(path, where, f"must be a 2-D matrix, got shape {M.shape}")
    if rows is not None and M.shape[0] != rows or cols is not None and M.shape[1] != cols:
        raise _err(path, where, f"must have shape ({rows}, {cols}), got {M.shape}")
    if np.any(np.isnan(M)) or np.any(np.isinf(M)):
        raise _err(path, where, "contains NaN or Inf")
    return M


def _vector(path, where, value, size, allow_inf=False):
    try:
        v = np.array(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise _err(path, where, "must be a list of numbers") from None
    if v.size != size:
        raise _err(path, where, f"must have {size} entries, got {v.size}")
    if np.any(np.isnan(v)) or (not allow_inf and np.any(np.isinf(v))):
        raise _err(path, where, "contains NaN" + ("" if allow_inf else " or Inf"))
    return v


def _int(path, where, value, minimum):
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise _err(path, where, f"must be an integer >= {minimum}, got {value!r}")
    return value


def _box_or_poly(path, s, prefix, dim, letter):
    lo, hi = s.get(f"{prefix}_lower"), s.get(f"{prefix}_upper")
    PA, Pb = s.get(f"{letter}_A"), s.get(f"{letter}_b")
    if PA is not None or Pb is not None:
        if PA is None or Pb is None:
            raise _err(path, f"{letter}_A/{letter}_b", "give both or neither")
        A = _matrix(path, f"{letter}_A", PA, cols=dim)
        b = _vector(path, f"{letter}_b", Pb, A.shape[0])
        return Polytope(A, b)
    lo = np.full(dim, -math.inf) if lo is None else _vector(path, f"{prefix}_lower", lo, dim, True)
    hi = np.full(dim, math.inf) if hi is None else _vector(path, f"{prefix}_upper", hi, dim, True)
    if np.any(lo > hi):
        raise _err(path, f"{prefix}_lower", "a lower bound exceeds its upper bound")
    return Polytope.from_box(lo, hi)


def load_config(path=None) -> AnalysisConfig:
    """Parse and validate a configuration (the built-in quadcopter when ``path`` is None)."""
    path = Path(path) if path is not None else BUILTIN
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    ana = raw.get("analysis", {})
    camp = raw.get("campaign", {})
    if not isinstance(ana, dict) or not isinstance(camp, dict):
        raise _err(path, "analysis/campaign", "must be tables")
    model = ana.get("model")
    if model not in (None, "quadcopter"):
        raise _err(path, "analysis.model", f"unknown model {model!r} (known: 'quadcopter')")
    cfg = AnalysisConfig(
        str(path), str(ana.get("name", path.stem)), model,
        _int(path, "analysis.seed", ana.get("seed", 0), 0),
        _int(path, "campaign.samples", camp.get("samples", 200), 1),
        _int(path, "campaign.steps", camp.get("steps", 50), 1),
        _int(path, "campaign.quick_samples", camp.get("quick_samples", 40), 1), raw=raw,
    )
    subs = raw.get("subsystem")
    if not isinstance(subs, list) or not subs:
        raise _err(path, "subsystem", "at least one [[subsystem]] table is required")
    quad_systems = None
    if model == "quadcopter":
        from controllers.quadcopter import Quadcopter

        quad_systems = Quadcopter().subsystems()
    names = set()
    for i, s in enumerate(subs):
        where = f"subsystem[{i}]"
        name = s.get("name")
        if not isinstance(name, str) or not name:
            raise _err(path, f"{where}.name", "a non-empty string is required")
        if name in names:
            raise _err(path, f"{where}.name", f"duplicate subsystem name {name!r}")
        names.add(name)
        where = f"subsystem '{name}'"
        if quad_systems is not None:
            if name not in quad_systems:
                raise _err(path, f"{where}.name", f"the quadcopter has no subsystem {name!r} "
                           f"(known: {sorted(quad_systems)})")
            system = quad_systems[name]
        else:
            if "A" in s:
                A = _matrix(path, f"{where}.A", s["A"])
                if A.shape[0] != A.shape[1]:
                    raise _err(path, f"{where}.A", f"must be square, got {A.shape}")
                B = _matrix(path, f"{where}.B", s.get("B"), rows=A.shape[0])
                Ts = s.get("Ts")
                disc = (A, B)
            elif "Ac" in s:
                Ac = _matrix(path, f"{where}.Ac", s["Ac"])
                Bc = _matrix(path, f"{where}.Bc", s.get("Bc"), rows=Ac.shape[0])
                Ts = s.get("Ts")
                if not isinstance(Ts, (int, float)) or Ts <= 0:
                    raise _err(path, f"{where}.Ts", "a positive sampling time is required with Ac/Bc")
                from mpcverify.system import zoh

                disc = zoh(Ac, Bc, float(Ts))
            else:
                raise _err(path, f"{where}.A", "give A and B (discrete) or Ac, Bc and Ts")
            n, m = disc[1].shape
            X = _box_or_poly(path, s, "x", n, "X")
            U = _box_or_poly(path, s, "u", m, "U")
            system = LinearSystem(disc[0], disc[1], X, U, Ts=Ts, name=name)
        n, m = system.n, system.m
        Q = _matrix(path, f"{where}.Q", s.get("Q"), rows=n, cols=n)
        R = _matrix(path, f"{where}.R", s.get("R"), rows=m, cols=m)
        if np.min(np.linalg.eigvalsh((R + R.T) / 2)) <= 0:
            raise _err(path, f"{where}.R", "must be positive definite")
        if np.min(np.linalg.eigvalsh((Q + Q.T) / 2)) < -1e-12:
            raise _err(path, f"{where}.Q", "must be positive semidefinite")
        N = _int(path, f"{where}.N", s.get("N"), 1)
        tcs = s.get("terminal_cost", ["seed", "textbook"])
        if isinstance(tcs, str):
            tcs = [tcs]
        if not tcs or any(t not in ("seed", "textbook") for t in tcs):
            raise _err(path, f"{where}.terminal_cost", "entries must be 'seed' or 'textbook'")
        starts = s.get("start_states", [])
        X0 = (np.zeros((0, n)) if not starts else _matrix(path, f"{where}.start_states", starts, cols=n))
        cfg.subsystems.append(SubsystemSpec(name, system, Q, R, N, list(tcs), X0))
    return cfg
