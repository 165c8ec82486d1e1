"""The NMPC with certified Chen–Allgöwer terminal ingredients, and the seed's NMPC judged
by the same checks beside it (terminal certificate, path constraints, campaigns)."""

from __future__ import annotations

from .. import figures
from .base import Context, Explanation, Section, register
from .campaigns import CAMPAIGN_EXPLANATIONS, campaign_table
from .layout import num
from .quad_nmpc import fly_path
from .quad_nonlinear_tracking import FLIGHT_EXPLANATIONS

TERMINAL_EXPLANATIONS = {
    "terminal.input_admissible": Explanation(
        "local controller κ keeps the rotor limits on Ω_α", "slack of the rotor limit",
        "the terminal region claims states where κ saturates the rotors",
        "a smaller α (the certificate's α is the largest it can prove)"),
    "terminal.set_in_X": Explanation(
        "terminal region inside the configured state constraints", "slack of the state row",
        "the terminal region reaches outside X", "a smaller α"),
    "terminal.lyapunov_decrease": Explanation(
        "V_f(f(x, κ(x))) − V_f(x) ≤ −ℓ(x, κ(x)) on Ω_α (nonlinear model)",
        "−(bound on the decrease relative to V_f)",
        "no stability or recursive-feasibility guarantee for the NMPC",
        "a smaller α, or a larger Lyapunov margin ε"),
}


#: The fix of a failing decrease of the NMPC's optimal value: the ingredients that imply it
#: (the linear designs' "use the DARE solution P" does not apply to an NMPC).
NMPC_DECREASE_FIX = ("give the NMPC certified terminal ingredients: terminal cost V_f and "
                     "terminal set Ω_α (the NMPC with terminal set of this section)")


def _campaign_explanations():
    return {k.replace("campaign.", "nmpc_campaign."): Explanation(
        v.title.replace("campaign:", "NMPC campaign:"), v.margin_units,
        v.consequence + " (NMPC, nominal model)",
        NMPC_DECREASE_FIX if k.endswith(("lyapunov_decrease", "value_decrease")) else v.fix)
        for k, v in CAMPAIGN_EXPLANATIONS.items()}


@register
class NMPCTerminal(Section):
    key = "nmpc_terminal"
    title = "Nonlinear MPC with certified terminal ingredients"
    order = 92
    models = ("quadcopter",)
    explanations = {**TERMINAL_EXPLANATIONS, **FLIGHT_EXPLANATIONS, **_campaign_explanations()}

    @classmethod
    def applies(cls, cfg):
        ok, why = super().applies(cfg)
        if ok and not cfg.quadcopter.nmpc_terminal:
            return False, "[quadcopter.nmpc] terminal = false"
        return ok, why

    def compute(self, ctx: Context) -> None:
        from controllers.nmpc import (
            NonlinearMPC,
            StateConstraints,
            nmpc_campaign_spec,
            nmpc_start_states,
            rk4_model,
            terminal_design,
        )
        from controllers.quadcopter import Quadcopter
        from mpcverify.campaign import run_campaign
        from mpcverify.nonlinear_terminal import check_nonlinear_terminal

        qc = ctx.config.quadcopter
        quad = Quadcopter()
        self.qc, self.u_limits = qc, (quad.p.u_min, quad.p.u_max)
        tilt = qc.nmpc_tilt_limit_rad or None
        sc = StateConstraints.box({3: (-tilt, tilt), 4: (-tilt, tilt)}) if tilt else None
        self.tilt = tilt
        Q, R, N, h = qc.nmpc_Q, qc.nmpc_R, qc.nmpc_N, qc.nmpc_h
        ctx.log("  NMPC terminal ingredients: designing (cached after the first run)")
        # --quick: one Lyapunov margin and a coarser bisection (a smaller, still certified alpha)
        quick = {"epsilon_fractions": (0.9,), "bisection_steps": 2} if ctx.quick else {}
        ing, cons = terminal_design(quad, Q, R, h, sc, cache=True, **quick)
        self.ing = ing
        model = rk4_model(quad, h)
        labels = dict(names=qc.state_names, units=qc.state_units, input_names=qc.input_names,
                      input_units=qc.input_units)
        self.certificate = check_nonlinear_terminal(model, ing, cons, name="quadcopter",
                                                    samples=2000 if ctx.quick else 20000,
                                                    seed=ctx.seed)
        for c in self.certificate:
            self.add(c, design="nmpc_terminal", **labels)
        # a slightly larger alpha: what the bound says there, and what sampling finds
        self.above = {c.id: c for c in check_nonlinear_terminal(
            model, ing.with_changes(alpha=1.1 * ing.alpha), cons, name="quadcopter",
            samples=1000 if ctx.quick else 4000, seed=ctx.seed)}["terminal.lyapunov_decrease"]
        # compiled (built once per problem and machine, then cached) unless --quick, whose few
        # solves do not repay the build
        compiled = not ctx.quick
        nm = NonlinearMPC(quad, N=N, Q=Q, R=R, h=h, terminal=ing, state_constraints=sc,
                          compiled=compiled)
        fly_path(self, ctx, nm, tilt, "nmpc_terminal")
        seed = ctx.results.get("nmpc")   # the seed NMPC's flight, judged by the same checks
        self.seed_entries = {} if seed is None else {e.assumption: e for e in seed.entries}
        self.workers = ctx.workers
        total = ctx.samples if ctx.samples_override is None else ctx.samples_override
        n = max(1, int(round(qc.nmpc_campaign_share * total)))
        steps = qc.nmpc_quick_campaign_steps if ctx.quick else qc.nmpc_campaign_steps
        X0 = nmpc_start_states(n, ctx.seed)
        self.campaigns = []
        for label, design, term, cons_x in (("seed NMPC (no terminal set)", "nmpc", None, None),
                                            ("NMPC + terminal set", "nmpc_terminal", ing, sc)):
            spec = nmpc_campaign_spec(quad, term, N=N, Q=Q, R=R, state_constraints=cons_x,
                                      steps=steps, compiled=compiled)
            camp = run_campaign(spec, X0, workers=ctx.workers, scheduler=ctx.scheduler,
                                progress=ctx.progress, chunk_size=max(2, n // 16))
            for c in camp.checks("quadcopter"):
                self.add(c, assumption=c.id.replace("campaign.", "nmpc_campaign."), design=design,
                         **labels)
            self.campaigns.append((label, camp))
            ctx.log(f"  NMPC campaign {label}: {n} x {steps} steps in {camp.seconds:.1f} s")

    def side_by_side(self) -> list[list[str]]:
        """One row per check, the seed NMPC beside the NMPC with terminal set (verdict and
        relative margin); a check the seed's design does not have says so."""
        own = {e.assumption: e for e in self.entries if e.design == "nmpc_terminal"}
        seed = {**self.seed_entries,
                **{e.assumption: e for e in self.entries if e.design == "nmpc"}}
        order = [a for a in own if not a.startswith("nmpc_campaign.")] + \
                [a for a in own if a.startswith("nmpc_campaign.")]

        def cell(e):
            if e is None:
                return "—"
            return f"{e.verdict.upper()} ({num(e.check.margin, 3)})"

        rows = [["check", "seed NMPC (no terminal set)", "NMPC + terminal set"]]
        for a in order:
            s_e = seed.get(a)
            rows.append([a, "no terminal ingredients" if a.startswith("terminal.") and s_e is None
                         else cell(s_e), cell(own[a])])
        return rows

    def data(self) -> dict:
        ing = self.ing
        return {"alpha": ing.alpha, "epsilon": ing.epsilon, "K": ing.K, "P": ing.P,
                "half_widths": ing.half_widths(), "design": ing.details,
                "above_alpha": self.above.to_dict(), "duration_s": self.duration,
                "metrics": self.metrics, "solver": self.solver_label,
                "side_by_side": self.side_by_side(),
                "campaigns": {lab: camp.to_dict() for lab, camp in self.campaigns},
                "flight": {"t": self.log.t, "x": self.log.x, "u": self.log.u, "ref": self.log.ref}}

    def flowables(self, doc) -> list:
        ing, qc, m = self.ing, self.qc, self.metrics
        w = ing.half_widths()
        dec = next(c for c in self.certificate if c.id.endswith("terminal.lyapunov_decrease"))
        widths = ", ".join(f"{nm} ±{num(v, 3)} {u}" for nm, v, u in
                           zip(qc.state_names, w, qc.state_units))
        above = self.above
        a, b = figures.flight_figure(self.log, qc.state_names, qc.state_units, qc.input_names,
                                     self.tilt, self.u_limits)
        camp0 = self.campaigns[0][1]
        return [doc.heading(self.title), doc.p(
            "The seed drops the NMPC's terminal constraint 'due to the complexity of calculating "
            "an invariant set'. Here the quasi-infinite-horizon ingredients of Chen & Allgöwer "
            "(1998; Rawlings, Mayne & Diehl 2017, §2.5.5) are built at hover for the RK4 model: "
            "κ(x) = u_s − K Δx (LQR gain of the linearization with the NMPC's Q, R), "
            f"V_f = Δx'PΔx with A_K'PA_K − (1 − ε)P = −(Q + K'RK), ε = {num(ing.epsilon, 3)}, and "
            f"Ω_α = {{V_f ≤ α}} with α = {num(ing.alpha, 4)}, "
            + ("the largest value the bound certifies"
               if above.verdict != "pass" else
               "a value the bound certifies (not the largest: the bound certifies 1.1 α as well; "
               "--quick bisects coarsely, a full run finds a larger α)")
            + f" ({ing.details.get('limited_by')}; the rotor limits alone would allow "
            f"α = {num(ing.details.get('alpha_constraints'), 4)}). The bound is rigorous: "
            "interval enclosures of the closed loop's second derivatives over a box cover of "
            "Ω_α bound the nonlinear remainder, and the linear part contributes −ε V_f. Beside "
            f"it, sampling finds at most D/V_f = {num(dec.details.get('sampled_max'), 3)} "
            f"(bound {num(dec.details.get('rigorous_upper'), 3)}). At 1.1 α the decrease "
            f"condition is {above.verdict} (rigorous bound "
            f"{num(above.details.get('rigorous_upper'), 3)}, sampled "
            f"{num(above.details.get('sampled_max'), 3)}"
            + (f"; {above.details['reason']}" if above.details.get("reason") else "") + "). "
            f"The region's half-widths: {widths}."),
            doc.p(
            "The NMPC with V_f as terminal cost and Δx_N ∈ Ω_α as terminal constraint flies the "
            f"'MPC' path: largest |roll| {num(m['max_roll_rad'], 3)} rad, |pitch| "
            f"{num(m['max_pitch_rad'], 3)} rad, RMS position error {num(m['rms_error_xyz_m'], 3)} m; "
            f"solver {self.solver_label}, solve time (wall, this run) median "
            f"{num(1e3 * m['median_solve_time_s'], 3)} ms, worst "
            f"{num(1e3 * m['max_solve_time_s'], 3)} ms. Both NMPCs are then run in a campaign on "
            f"their own prediction model from the same {camp0.trajectories} start states about "
            f"hover, {camp0.settings.get('steps_per_trajectory')} steps each ("
            + "; ".join(f"{lab}: {num(c.seconds, 3)} s" for lab, c in self.campaigns)
            + f" wall with {self.workers} worker{'s' if self.workers > 1 else ''}): recursive "
            "feasibility and the decrease V(x⁺) − V(x) ≤ −ℓ of the optimal value, which the "
            "terminal ingredients imply and the seed's design has no reason to satisfy. A solve "
            "that fails (after the IPOPT fallback) is a solver failure, never an infeasibility. "
            "Verdicts side by side (margin, in the check's units, in brackets):"),
            doc.table(self.side_by_side(), [3.2, 2.4, 2.4], font_size=6.5),
            doc.p("Failure counts with their one-sided 95 % Clopper–Pearson upper bounds on the "
                  "failure probability:"),
            campaign_table(doc, self.campaigns),
            doc.figure(a, "NMPC with terminal set: 3-D path and reference, positions, rotor "
                          "commands with the rotor limits."),
            doc.figure(b, "Tilt angles of the NMPC with terminal set.")]
