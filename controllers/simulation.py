"""Closed loops on the nonlinear quadcopter: merged subsystem controllers, offset-free, NMPC."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpcverify.campaign import nominal_closed_loop, settling_time
from polyset.errors import InvalidInputError

from .mpc import OffsetFreeMPC, TrackingMPC
from .quadcopter import SUBSYSTEMS, Quadcopter, mpc_reference

# Tunings are not model facts: they are the design's, and they live in its config (the
# built-in design's in reports/builtin/quadcopter.toml). Every function here takes them as
# arguments, ``{subsystem: (Q, R, N)}``.


def linear_angle_limit() -> float:
    """The linear design's roll/pitch limit [rad] (the x and y subsystems' state bound)."""
    return max(abs(v) for s in SUBSYSTEMS if s.state_bounds for b in s.state_bounds.values()
               for v in b)


@dataclass
class FlightLog:
    t: np.ndarray
    x: np.ndarray          # (T+1, 12)
    u: np.ndarray          # (T, 4) rotor commands applied (before bias)
    ref: np.ndarray        # (T, 4)
    feasible: np.ndarray   # (T,) bool
    solve_time: np.ndarray
    extra: dict = field(default_factory=dict)

    def metrics(self, quad: Quadcopter, angle_limit: float | None = None) -> dict:
        """Tracking errors, angles, saturation, solver figures. ``angle_limit_violations``
        counts samples with |roll| or |pitch| above ``angle_limit`` (default: the linear
        design's bound; pass ``math.inf`` for a controller without that constraint)."""
        angle_limit = linear_angle_limit() if angle_limit is None else angle_limit
        pos = self.x[1:, [9, 10, 11, 5]]
        err = pos - self.ref
        u = self.u
        sat = np.mean(np.any((u <= quad.p.u_min + 1e-9) | (u >= quad.p.u_max - 1e-9), axis=1))
        ang = np.abs(self.x[:, [3, 4]])
        return {
            "rms_error_xyz_m": float(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1)))),
            "rms_error_yaw_rad": float(np.sqrt(np.mean(err[:, 3] ** 2))),
            "max_roll_rad": float(ang[:, 0].max()), "max_pitch_rad": float(ang[:, 1].max()),
            "angle_limit_violations": int(np.sum(np.any(ang > angle_limit + 1e-6, axis=1))),
            "rotor_saturation_time_s": float(sat * len(u) * quad.p.Ts),
            "infeasible_steps": int(np.sum(~self.feasible)),
            "median_solve_time_s": float(np.median(self.solve_time)),
            "max_solve_time_s": float(np.max(self.solve_time)),
            "final_z_error_m": float(err[-1, 2]),
        }


def tracking_controllers(quad: Quadcopter, tuning: dict) -> dict:
    """The four tracking MPCs, ``tuning = {subsystem: (Q, R, N)}``."""
    subs = quad.subsystems()
    return {s.name: TrackingMPC(subs[s.name], *tuning[s.name], output=s.output)
            for s in SUBSYSTEMS}


def fly_merged(quad: Quadcopter, controllers: dict, Tf: float = 40.0, x0=None, bias=None,
               offset_free: OffsetFreeMPC | None = None, reference=mpc_reference) -> FlightLog:
    """Four subsystem controllers merged into rotor commands, on the nonlinear model.

    When a subsystem's problem is infeasible the step is logged and its input held at 0
    (the failure is counted, never hidden). With ``offset_free``, the z-controller is the
    offset-free one, driven by its observer on the measured height.
    """
    steps = int(round(Tf / quad.p.Ts))
    x = np.zeros(12) if x0 is None else np.asarray(x0, float)
    xs_hist, us_hist, refs, feas, times, d_hat = [x], [], [], [], [], []
    for k in range(steps):
        t = k * quad.p.Ts
        r = reference(t)
        v = {}
        ok = True
        dt_total = 0.0
        for s in SUBSYSTEMS:
            r_s = {"x": r[0], "y": r[1], "z": r[2], "yaw": r[3]}[s.name]
            xs_local = x[list(s.states)]
            if s.name == "z" and offset_free is not None:
                res = offset_free.solve(None, r_s)
            else:
                res = controllers[s.name].solve(xs_local, r_s)
            dt_total += res.solve_time
            if res.feasible:
                v[s.name] = res.u
            else:
                ok = False
                v[s.name] = np.zeros(1)
        u = quad.merge_inputs(v)
        y_k = x[11]  # measured height at time k, before the step
        x = quad.step(x, u, bias)
        if offset_free is not None:
            d_hat.append(offset_free.z[offset_free.system.n:].copy())
            offset_free.observe(y_k, v["z"])
        xs_hist.append(x)
        us_hist.append(u)
        refs.append(r)
        feas.append(ok)
        times.append(dt_total)
    extra = {"d_hat": np.array(d_hat)} if offset_free is not None else {}
    return FlightLog(np.arange(steps + 1) * quad.p.Ts, np.array(xs_hist), np.array(us_hist),
                     np.array(refs), np.array(feas), np.array(times), extra)


def fly_nmpc(quad: Quadcopter, nmpc, Tf: float = 40.0, x0=None, reference=mpc_reference) -> FlightLog:
    steps = int(round(Tf / quad.p.Ts))
    x = np.zeros(12) if x0 is None else np.asarray(x0, float)
    xs_hist, us_hist, refs, feas, times = [x], [], [], [], []
    u_prev = np.full(4, quad.p.hover_input)
    for k in range(steps):
        r = reference(k * quad.p.Ts)
        res = nmpc.solve(x, r)
        u = res.u if res.feasible else u_prev
        x = quad.step(x, u)
        u_prev = u
        xs_hist.append(x)
        us_hist.append(u)
        refs.append(r)
        feas.append(res.feasible)
        times.append(res.solve_time)
    return FlightLog(np.arange(steps + 1) * quad.p.Ts, np.array(xs_hist), np.array(us_hist),
                     np.array(refs), np.array(feas), np.array(times))


class MergedController:
    """The four subsystem controllers as one controller of the 12-state quadcopter.

    Implements :class:`mpcverify.protocol.BatchController`: ``solve(x)`` splits ``x`` into
    the subsystem states, solves the four problems and merges their inputs into rotor
    commands ``u = u_hover + Σ t_k v_k``. Feasible only when all four are; ``value`` is the
    sum of the four optimal values (a Lyapunov candidate for the merged loop when each is
    one). ``solve_many(X)`` does the same for every row of ``X`` with each subsystem's
    ``solve_many`` (one batch call per subsystem), so a campaign runs its trajectories in
    lockstep.

    ``z_controller`` may replace the z-controller; one with internal state (``reset``, e.g.
    an :class:`ObserverController`) makes the merged controller a
    :class:`MergedObserverController`, which has ``reset`` and no ``solve_many`` (a campaign
    then runs one trajectory at a time).
    """

    def __new__(cls, quad=None, controllers=None, z_controller=None):
        if cls is MergedController and hasattr(z_controller, "reset"):
            cls = MergedObserverController
        return super().__new__(cls)

    def __init__(self, quad: Quadcopter, controllers: dict, z_controller=None):
        self.quad, self.controllers, self.z_controller = quad, controllers, z_controller

    def _controller(self, name: str):
        return self.z_controller if (name == "z" and self.z_controller is not None) \
            else self.controllers[name]

    def _subsystem_reference(self, reference, k: int):
        """The reference handed to the controller of subsystem ``k`` (in ``SUBSYSTEMS``
        order): none here, the subsystem controllers regulate to their own targets."""
        return None

    def solve(self, x, reference=None):
        from mpcverify.protocol import ControlResult

        x = np.asarray(x, float)
        v, value, t, status = {}, 0.0, 0.0, []
        for k, s in enumerate(SUBSYSTEMS):
            ctrl = self._controller(s.name)
            res = (ctrl.solve(x) if ctrl is self.z_controller
                   else ctrl.solve(x[list(s.states)], self._subsystem_reference(reference, k)))
            t += res.solve_time
            status.append(f"{s.name}:{res.status}")
            if not res.feasible:
                return ControlResult(None, False, "; ".join(status), solve_time=t)
            v[s.name] = res.u
            value += res.value
        return ControlResult(self.quad.merge_inputs(v), True, "optimal", value, solve_time=t,
                             info={"v": v})

    def solve_many(self, X, reference=None, rows=None):
        """:meth:`solve` for every row of ``X`` (``k x 12``), the same results row by row
        (``rows``: the trajectories of the rows, for a z-controller with internal state).

        Each subsystem's ``solve_many`` gets the whole batch; a row is feasible only when all
        four problems are, and its status lists the subsystems' statuses up to the first
        infeasible one, as :meth:`solve` does. The rotor commands are merged in the order
        of :meth:`Quadcopter.merge_inputs`, elementwise, so a row does not depend on the
        others.
        """
        from mpcverify.protocol import ControlResult

        X = np.atleast_2d(np.asarray(X, float))
        k = len(X)
        per_sub = [self.z_controller.solve_many(X, None, rows=rows)
                   if s.name == "z" and self.z_controller is not None
                   else self._controller(s.name).solve_many(X[:, list(s.states)],
                                                            self._subsystem_reference(reference, k))
                   for k, s in enumerate(SUBSYSTEMS)]
        V = np.zeros((k, len(SUBSYSTEMS)))
        rows = []  # (feasible, status, value, seconds) per row
        for i in range(k):
            value, t, status, ok = 0.0, 0.0, [], True
            for j, (s, results) in enumerate(zip(SUBSYSTEMS, per_sub)):
                res = results[i]
                t += res.solve_time
                status.append(f"{s.name}:{res.status}")
                if not res.feasible:
                    ok = False
                    break
                V[i, j] = float(res.u[0])
                value += res.value
            rows.append((ok, "; ".join(status), value, t))
        U = self.quad.merge_inputs_many(V)
        names = [s.name for s in SUBSYSTEMS]
        return [ControlResult(U[i], True, "optimal", value, solve_time=t,
                              info={"v": dict(zip(names, V[i:i + 1].T))})
                if ok else ControlResult(None, False, status, solve_time=t)
                for i, (ok, status, value, t) in enumerate(rows)]

    def stage_cost(self, x, u, reference=None) -> float:
        """Sum of the subsystem stage costs at ``x`` and the rotor commands ``u``.

        The subsystem inputs are recovered from ``u``: ``v = T^{-1} (u - u_hover)`` with
        ``T = [t_x t_y t_z t_yaw]`` (orthogonal columns, invertible).
        """
        return float(self.stage_cost_many(np.asarray(x, float)[None], np.asarray(u, float)[None])[0])

    def stage_cost_many(self, X, U, reference=None) -> np.ndarray:
        """:meth:`stage_cost` for every row of ``X`` (``k x 12``) and ``U`` (``k x 4``),
        row-wise (``einsum``: a row's cost does not depend on the other rows)."""
        X = np.atleast_2d(np.asarray(X, float))
        T = np.column_stack([s.direction for s in SUBSYSTEMS])
        V = np.einsum("ij,kj->ki", np.linalg.inv(T), np.atleast_2d(U) - self.quad.p.hover_input)
        total = np.zeros(len(X))
        for k, s in enumerate(SUBSYSTEMS):
            ctrl = self.controllers[s.name]
            mpc = getattr(ctrl, "mpc", ctrl)
            total += mpc.stage_cost_many(X[:, list(s.states)], V[:, k:k + 1])
        return total


class MergedObserverController(MergedController):
    """A :class:`MergedController` whose z-controller has internal state (an observer).

    ``reset()`` starts a trajectory. When the z-controller also has ``reset_many`` (an
    :class:`ObserverController` has), this is a
    :class:`~mpcverify.protocol.StatefulBatchController`: ``reset_many(k)`` starts ``k``
    trajectories and ``solve_many(X, reference, rows)`` advances them in lockstep (the three
    stateless subsystems batched, the observer's trajectory per row), with the results of
    ``k`` separate ``reset()``/``solve`` runs.
    """

    def reset(self):
        self.z_controller.reset()

    @property
    def reset_many(self):
        if not hasattr(self.z_controller, "reset_many"):  # hasattr(self, "reset_many") is False
            raise AttributeError(f"{type(self.z_controller).__name__} has no reset_many: one "
                                 "trajectory at a time")
        return self.z_controller.reset_many


class ObserverController:
    """An :class:`OffsetFreeMPC` driven by the measured height inside a campaign.

    At each call with the plant state ``x_k`` it first updates the observer with the previous
    measurement and input, then solves from the estimate; ``reset()`` starts a trajectory,
    whose first measurement initializes the measured coordinate of the estimate (the others,
    and the disturbance, start at 0).
    """

    def __init__(self, offset_free: OffsetFreeMPC, measured_index: int = 11):
        self.of, self.idx = offset_free, measured_index
        self.reset()

    def reset(self):
        self.of.reset()
        self._prev = None

    def solve(self, x, reference=None):
        saved = None if self._prev is None else (self.of.z, self._prev)
        out, state = self._advance(np.asarray(x, float)[None], reference, [saved])
        self.of.z, self._prev = state[0]
        return out[0]

    def reset_many(self, k: int) -> None:
        """Start ``k`` trajectories, each with a fresh observer (as :meth:`reset`)."""
        self._trajectories = [None] * int(k)  # per trajectory: (estimate, last (y, u))

    def solve_many(self, X, reference=None, rows=None) -> list:
        """:meth:`solve` for trajectory ``rows[i]`` at the (full) state ``X[i]``, each
        trajectory with its own observer, all advanced together: the same numbers as one
        :meth:`reset` and :meth:`solve` run per trajectory (both go through the same
        row-wise code, :meth:`_advance`)."""
        X = np.atleast_2d(np.asarray(X, float))
        rows = range(len(X)) if rows is None else rows
        out, state = self._advance(X, reference, [self._trajectories[int(r)] for r in rows])
        for r, st in zip(rows, state):
            self._trajectories[int(r)] = st
        return out

    def _advance(self, X, reference, saved):
        """One step of the trajectories whose full states are the rows of ``X`` and whose
        observer states are ``saved`` (``(estimate, (y, u))`` of the previous step, or None
        at the start): the observer steps of the rows at once
        (:meth:`~controllers.mpc.OffsetFreeMPC.observe_many`), then one batch of targets
        and QPs (:meth:`~controllers.mpc.OffsetFreeMPC.solve_estimates`). Returns the
        results and the new observer states."""
        of = self.of
        n, m = of.system.n, of.system.m
        Y = X[:, [self.idx]]
        Z = np.zeros((len(X), n + m))
        Z[:, int(np.argmax(of.C.ravel()))] = Y[:, 0]   # a fresh estimate: the measurement
        have = [j for j, sv in enumerate(saved) if sv is not None]
        if have:
            Z[have] = of.observe_many(np.array([saved[j][0] for j in have]),
                                      np.array([[saved[j][1][0]] for j in have]),
                                      np.array([np.atleast_1d(saved[j][1][1]) for j in have]))
        out = of.solve_estimates(Z, reference)
        state = [(Z[j].copy(), (float(Y[j, 0]), r.u if r.feasible else np.zeros(m)))
                 for j, r in enumerate(out)]
        return out, state


def regulator_controllers(quad: Quadcopter, variant: str, tuning: dict) -> dict:
    """The four regulators, ``tuning = {subsystem: (Q, R, N)}``, terminal cost ``variant``."""
    from .mpc import LinearMPC

    subs = quad.subsystems()
    return {s.name: LinearMPC(subs[s.name], tuning[s.name][0], tuning[s.name][1],
                              tuning[s.name][2], terminal_cost=variant) for s in SUBSYSTEMS}


def nonlinear_plant(quad: Quadcopter | None = None, bias=None, integrator: str = "rk4"):
    """The nonlinear quadcopter as a campaign plant (rotor commands in, state after Ts out).

    ``integrator="rk4"`` (default): :meth:`Quadcopter.step_many`, fixed-step RK4 with
    :data:`~controllers.quadcopter.RK4_SUBSTEPS` sub-steps, a whole chunk of trajectories
    per call (``step`` is the same on one row, so lockstep and one-at-a-time campaigns see
    the same plant). ``"rk45"``: :meth:`Quadcopter.step`, adaptive ``solve_ivp`` one state
    at a time (the reference path; no ``step_many``). The integration error of each is
    stated in those methods' docstrings and measured by ``bench/bench_nonlinear.py``.
    """
    from mpcverify.campaign import Plant

    quad = quad or Quadcopter()
    if integrator == "rk45":
        return Plant(lambda x, u: quad.step(x, u, bias), "nonlinear quadcopter (RK45)")
    if integrator != "rk4":
        raise InvalidInputError(f"unknown integrator {integrator!r} (expected 'rk4' or 'rk45')")

    def step_many(X, U):
        return quad.step_many(X, U, bias)

    return Plant(lambda x, u: step_many(np.asarray(x, float)[None], np.asarray(u, float)[None])[0],
                 "nonlinear quadcopter (RK4)", step_many)


def product_samples(sets: dict, n: int, seed: int = 0) -> np.ndarray:
    """``n`` full 12-states, each subsystem part uniform in its set: uniform on the product."""
    X = np.zeros((n, 12))
    for k, s in enumerate(SUBSYSTEMS):
        X[:, list(s.states)] = sets[s.name].sample(n, seed + k)
    return X


def quad_state_bounds() -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)``: the subsystems' state bounds on the 12-state (rad; ``±inf`` where
    a state is unconstrained), exactly as the subsystems state them."""
    lo, hi = np.full(12, -np.inf), np.full(12, np.inf)
    for s in SUBSYSTEMS:
        for j, (a, b) in s.state_bounds.items():
            lo[s.states[j]], hi[s.states[j]] = a, b
    return lo, hi


def quad_constraint_sets(quad: Quadcopter | None = None):
    """``X``: the subsystems' state bounds (|roll|, |pitch| <= 0.035 rad) on the 12-state
    (:func:`quad_state_bounds`); ``U``: rotor commands in [u_min, u_max]."""
    from polyset import Polytope

    quad = quad or Quadcopter()
    lo, hi = quad_state_bounds()
    return (Polytope.from_box(lo, hi),
            Polytope.from_box(np.full(4, quad.p.u_min), np.full(4, quad.p.u_max)))


def _step_run(system, solve, x0, reference: float, output: int, steps: int) -> dict:
    """Closed loop ``x+ = A x + B u`` of the linear subsystem under ``solve(x)``."""
    X_, U_, feasible = nominal_closed_loop(system, solve, x0, steps)
    y = X_[:, output]
    return {
        "system": system, "reference": reference, "output_index": output, "x": X_, "u": U_,
        "feasible": feasible, "settling_time_s": settling_time(y, system.Ts, target=reference),
        "final_error": float(abs(y[-1] - reference)),
        "in_X": bool(system.X.contains(X_).all()), "in_U": bool(system.U.contains(U_).all()),
    }


def tracking_steps(quad: Quadcopter | None, tuning: dict, references: dict,
                   steps: int = 75) -> dict:
    """The tracking task: each subsystem from rest to ``references[name]`` (the seed: x = y =
    z = -2 m, yaw = π/4) with the tracking MPC ``tuning[name] = (Q, R, N)``, on the
    subsystem's linear model.

    Per subsystem: the state and input trajectories, the settling time (5% band around the
    reference), the final error, and whether every problem was feasible and every state and
    input stayed in X and U.
    """
    quad = quad or Quadcopter()
    out = {}
    for sub in SUBSYSTEMS:
        system = quad.subsystem(sub.name)
        ctrl = TrackingMPC(system, *tuning[sub.name], output=sub.output)
        r = float(references[sub.name])
        out[sub.name] = _step_run(system, lambda x, c=ctrl, r=r: c.solve(x, r), np.zeros(system.n),
                                  r, sub.output, steps)
    return out


def regulation_steps(quad: Quadcopter | None, variant: str, tuning: dict,
                     steps: int = 75) -> dict:
    """The seed's regulation task: each subsystem from rest at 2 m (yaw: 45°) to the origin
    with the regulator ``tuning[name] = (Q, R, N)`` (``variant`` "seed": terminal cost ``Q``;
    "textbook": DARE ``P``), on the subsystem's linear model. Same record as
    :func:`tracking_steps`."""
    quad = quad or Quadcopter()
    ctrls = regulator_controllers(quad, variant, tuning)
    out = {}
    for sub in SUBSYSTEMS:
        system = quad.subsystem(sub.name)
        x0 = np.zeros(system.n)
        x0[sub.output] = np.pi / 4 if sub.name == "yaw" else 2.0
        out[sub.name] = _step_run(system, ctrls[sub.name].solve, x0, 0.0, sub.output, steps)
    return out
