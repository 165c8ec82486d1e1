"""Closed loops on the nonlinear quadcopter: merged subsystem controllers, offset-free, NMPC."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mpc import OffsetFreeMPC, TrackingMPC
from .quadcopter import SUBSYSTEMS, Quadcopter, mpc_reference

#: Table 2 of the seed (tracking): Q, R, N per subsystem.
TRACKING_TUNING = {
    "x": (np.diag([10.0, 100.0, 20.0, 50.0]), 10.0, 50),
    "y": (np.diag([10.0, 100.0, 20.0, 50.0]), 10.0, 50),
    "z": (np.diag([20.0, 800.0]), 1.0, 10),
    "yaw": (np.diag([20.0, 190.0]), 1.0, 10),
}
#: Table 1 of the seed (regulators).
REGULATOR_TUNING = {
    "x": (np.diag([0.0, 0.0, 0.0, 1.0]), 50.0, 15),
    "y": (np.diag([0.0, 0.0, 0.0, 1.0]), 50.0, 15),
    "z": (np.diag([0.0, 1.0]), 400.0, 10),
    "yaw": (np.diag([0.0, 1.0]), 20.0, 10),
}


@dataclass
class FlightLog:
    t: np.ndarray
    x: np.ndarray          # (T+1, 12)
    u: np.ndarray          # (T, 4) rotor commands applied (before bias)
    ref: np.ndarray        # (T, 4)
    feasible: np.ndarray   # (T,) bool
    solve_time: np.ndarray
    extra: dict = field(default_factory=dict)

    def metrics(self, quad: Quadcopter) -> dict:
        pos = self.x[1:, [9, 10, 11, 5]]
        err = pos - self.ref
        u = self.u
        sat = np.mean(np.any((u <= quad.p.u_min + 1e-9) | (u >= quad.p.u_max - 1e-9), axis=1))
        ang = np.abs(self.x[:, [3, 4]])
        return {
            "rms_error_xyz_m": float(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1)))),
            "rms_error_yaw_rad": float(np.sqrt(np.mean(err[:, 3] ** 2))),
            "max_roll_rad": float(ang[:, 0].max()), "max_pitch_rad": float(ang[:, 1].max()),
            "angle_limit_violations": int(np.sum(np.any(ang > 0.035 + 1e-6, axis=1))),
            "rotor_saturation_time_s": float(sat * len(u) * quad.p.Ts),
            "infeasible_steps": int(np.sum(~self.feasible)),
            "median_solve_time_s": float(np.median(self.solve_time)),
            "max_solve_time_s": float(np.max(self.solve_time)),
            "final_z_error_m": float(err[-1, 2]),
        }


def tracking_controllers(quad: Quadcopter, tuning=None) -> dict:
    tuning = tuning or TRACKING_TUNING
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
    xs_hist, us_hist, refs, feas, times = [x], [], [], [], []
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
            offset_free.observe(y_k, v["z"])
        xs_hist.append(x)
        us_hist.append(u)
        refs.append(r)
        feas.append(ok)
        times.append(dt_total)
    return FlightLog(np.arange(steps + 1) * quad.p.Ts, np.array(xs_hist), np.array(us_hist),
                     np.array(refs), np.array(feas), np.array(times))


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
