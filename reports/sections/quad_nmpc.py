"""The seed's nonlinear MPC (Sec. 6) along the path, judged by its own constraints."""

from __future__ import annotations

from functools import partial

from .. import figures
from .base import Context, Section, register
from .layout import num
from .quad_nonlinear_tracking import FLIGHT_EXPLANATIONS, flight_checks


def fly_path(section: Section, ctx: Context, nm, tilt_limit, design: str) -> None:
    """Fly the NMPC ``nm`` along the seed's "MPC" path (the whole path; ``--quick``: its
    first ``nmpc_quick_duration_s``), keep the log, metrics and solver on ``section`` and judge
    the flight by :func:`flight_checks` (rotor limits, and ``tilt_limit`` when given) as
    ``design``. ``section.u_limits`` must be set."""
    from controllers.quadcopter import mpc_reference
    from controllers.simulation import fly_nmpc

    qc = ctx.config.quadcopter
    section.solver_label = nm.solver_label
    section.duration = qc.nmpc_quick_duration_s if ctx.quick else qc.path_duration_s
    section.log = fly_nmpc(nm.quad, nm, Tf=section.duration,
                           reference=partial(mpc_reference, Tf=qc.path_duration_s))
    section.metrics = section.log.metrics(nm.quad, float("inf"))
    flight_checks(section, section.log, qc.state_names, qc.state_units, qc.input_names,
                  section.u_limits, tilt_limit, design)


@register
class NMPCFlight(Section):
    key = "nmpc"
    title = "Nonlinear MPC along the path"
    order = 90
    models = ("quadcopter",)
    explanations = FLIGHT_EXPLANATIONS

    def compute(self, ctx: Context) -> None:
        from controllers.nmpc import NonlinearMPC
        from controllers.quadcopter import Quadcopter

        qc = ctx.config.quadcopter
        quad = Quadcopter()
        self.qc, self.u_limits = qc, (quad.p.u_min, quad.p.u_max)
        nm = NonlinearMPC(quad, N=qc.nmpc_N, Q=qc.nmpc_Q, R=qc.nmpc_R, h=qc.nmpc_h,
                          compiled=not ctx.quick)   # built once per machine; --quick: uncompiled
        # the seed keeps only the rotor limits for its NMPC and drops the angle limits on purpose
        fly_path(self, ctx, nm, None, "nmpc")   # "nmpc": the design id of its campaign too

    def data(self) -> dict:
        return {"duration_s": self.duration, "metrics": self.metrics,
                "flight": {"t": self.log.t, "x": self.log.x, "u": self.log.u, "ref": self.log.ref}}

    def flowables(self, doc) -> list:
        m, qc = self.metrics, self.qc
        a, b = figures.flight_figure(self.log, qc.state_names, qc.state_units, qc.input_names,
                                     None, self.u_limits)
        partial_note = ("" if self.duration >= qc.path_duration_s else
                        f" In quick mode only the first {num(self.duration)} s of the path are flown.")
        return [doc.heading(self.title), doc.p(
            f"The seed's NMPC: the 12-state model, RK4 with step h = {num(qc.nmpc_h)} s, horizon "
            f"N = {qc.nmpc_N}, Q = diag({', '.join(num(v) for v in qc.nmpc_Q.diagonal())}), "
            f"R = diag({', '.join(num(v) for v in qc.nmpc_R.diagonal())}), no terminal "
            f"ingredients, and as its only constraint the rotor limits "
            f"{num(self.u_limits[0])} ≤ u_i ≤ {num(self.u_limits[1])} (the seed drops the angle "
            "limits of the linear design on purpose, so they are neither checked nor drawn "
            f"here).{partial_note} Largest |roll| {num(m['max_roll_rad'], 3)} rad, |pitch| "
            f"{num(m['max_pitch_rad'], 3)} rad; RMS position error {num(m['rms_error_xyz_m'], 3)} m; "
            f"rotors saturated {num(m['rotor_saturation_time_s'], 3)} s; solve time ({self.solver_label}, "
            f"wall, this run) median {num(1e3 * m['median_solve_time_s'], 3)} ms, worst "
            f"{num(1e3 * m['max_solve_time_s'], 3)} ms. Without terminal ingredients the "
            "suite has no stability or recursive-feasibility claim to check for this design: "
            "what is judged is its own constraints and its solver along the path."),
            doc.figure(a, "NMPC flight: 3-D path and reference, positions against their "
                          "references, rotor commands u1..u4 with the rotor limits (dotted red)."),
            doc.figure(b, "Tilt angles of the NMPC flight (the NMPC has no angle constraint).")]
