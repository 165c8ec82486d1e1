"""Closed-loop campaigns of every subsystem and design on its linear model."""

from __future__ import annotations

from functools import partial

from mpcverify.campaign import CHECKS, CampaignSpec, initial_states, linear_plant, run_campaign

from .base import Context, Explanation, Section, design_label, register
from .layout import esc, num

CRITERIA_SHORT = {"initial_feasibility": "initially feasible", "recursive_feasibility":
                  "recursively feasible", "solver_failure": "solver answered", "state_constraints": "x ∈ X",
                  "input_constraints": "u ∈ U",
                  "lyapunov_decrease": "V decreases by l", "value_decrease": "V decreases",
                  "convergence": "converges"}

CAMPAIGN_EXPLANATIONS = {
    "campaign.initial_feasibility": Explanation(
        "campaign: problem feasible at the sampled start states", "trajectories failing",
        "start states sampled from the computed feasible set are rejected by the controller",
        "compare the controller's constraints with the analysed sets"),
    "campaign.solver_failure": Explanation(
        "campaign: the controller's solver answered at every step", "trajectories affected",
        "some steps have no verdict: the solver stopped without an answer (not an infeasibility)",
        "raise the solver's iteration limit or check the problem's scaling"),
    "campaign.recursive_feasibility": Explanation(
        "campaign: feasible at k ⇒ feasible at k+1", "trajectories failing",
        "the controller loses feasibility in closed loop", "a terminal set invariant for the plant"),
    "campaign.state_constraints": Explanation(
        "campaign: states stay in X", "trajectories failing", "the closed loop violates X", ""),
    "campaign.input_constraints": Explanation(
        "campaign: inputs stay in U", "trajectories failing", "the applied inputs violate U", ""),
    "campaign.lyapunov_decrease": Explanation(
        "campaign: V(x⁺) − V(x) ≤ −l(x, u)", "trajectories failing",
        "the optimal cost is not a Lyapunov function along sampled trajectories",
        "terminal cost: use the DARE solution P"),
    "campaign.value_decrease": Explanation(
        "campaign: the optimal cost decreases", "trajectories failing",
        "the optimal cost increases along sampled trajectories", "terminal cost: use the DARE solution P"),
    "campaign.convergence": Explanation(
        "campaign: trajectories converge (criterion stated in the campaign section)",
        "trajectories failing", "sampled trajectories have not reached the target at the end of the run",
        "run longer, or a faster design"),
}


def criterion_text(settings: dict, Ts=None, entries=()) -> str:
    """The convergence criterion of a campaign in words: the statement of its convergence
    check when there is one (the engine states its criterion there), else from its settings."""
    for e in entries:
        if e.assumption.endswith("campaign.convergence") and e.check.details.get("statement"):
            return str(e.check.details["statement"])
    if settings.get("convergence_criterion"):
        return str(settings["convergence_criterion"])
    tol = settings.get("convergence_tol")
    steps = settings.get("steps_per_trajectory")
    when = f"after {steps} steps" + (f" ({num(steps * Ts)} s)" if Ts and steps else "")
    return (f"|x_T,i − x_s,i| ≤ {num(tol)} · r_i per state {when} (r_i the width of X, else "
            "the spread of the start states)" if tol is not None else f"as configured {when}")


def make_mpc(system, Q, R, N, variant, Xf):
    from controllers.mpc import LinearMPC

    return LinearMPC(system, Q, R, N, terminal_cost=variant, terminal_set=Xf)


def make_linear_plant(system):
    return linear_plant(system)


def campaign_table(doc, rows_in) -> object:
    """``rows_in``: ``[(label, CampaignResult)]`` -> a table of failure counts and bounds."""
    head = ["design", "n", *[CRITERIA_SHORT[c] for c in CHECKS]]
    rows = [head]
    for lab, camp in rows_in:
        skip = camp.settings.get("skip", ())
        undecided = {c.id for c in camp.checks() if c.verdict == "inconclusive"}
        rows.append([lab, str(camp.trajectories)] + [
            "n/a" if c in skip else f"{camp.failures.get(c, 0)} (≤{num(camp.upper_bound(c), 2)})"
            + (" ?" if f"campaign.{c}" in undecided else "") for c in CHECKS])
    return doc.table(rows, [3.2, 0.8] + [1.4] * len(CHECKS), font_size=6.5)


CAMPAIGN_TABLE_NOTE = ("Each cell: failing trajectories (one-sided 95 % Clopper–Pearson upper "
                       "bound on the failure probability); ? marks an undecided (inconclusive) "
                       "criterion, whose reason is on the findings page.")


@register
class LinearCampaigns(Section):
    key = "campaigns"
    title = "Closed-loop campaigns (linear model)"
    order = 40
    requires = ("sets",)
    explanations = CAMPAIGN_EXPLANATIONS

    def compute(self, ctx: Context) -> None:
        sets = ctx.section("sets")
        self.model = ctx.config.model
        self.results = {}
        self.samples, self.steps = ctx.samples, ctx.steps
        for name, s in sets.subsystems.items():
            spec, sysk = s.spec, s.spec.system
            X0 = initial_states(s.feasible.set, ctx.samples, seed=ctx.seed)
            for variant in spec.terminal_costs:
                cspec = CampaignSpec(partial(make_mpc, sysk, spec.Q, spec.R, spec.N, variant,
                                             s.terminal.set),
                                     partial(make_linear_plant, sysk), sysk.X, sysk.U,
                                     steps=ctx.steps, name=f"{name}/{variant}",
                                     convergence_tol=ctx.config.options.get("campaign", {}).get(
                                         "convergence_tol", 0.05),
                                     convergence_atol=spec.options.get("convergence_atol"))
                camp = run_campaign(cspec, X0, workers=ctx.workers, scheduler=ctx.scheduler,
                                    progress=ctx.progress)
                self.add_all(camp.checks(name), design=variant, names=spec.state_names,
                             units=spec.state_units, input_names=spec.input_names,
                             input_units=spec.input_units)
                self.results[(name, variant)] = (camp, sysk.Ts)
                ctx.log(f"  [{name}] {variant}: campaign {camp.trajectories} trajectories, failures "
                        f"{ {k: v for k, v in camp.failures.items() if v} or 'none'}")

    def data(self) -> dict:
        return {f"{n}/{v}": camp.to_dict() for (n, v), (camp, _) in self.results.items()}

    def flowables(self, doc) -> list:
        if not self.results:
            return []
        (camp0, Ts0) = next(iter(self.results.values()))
        rows = [(f"{n}: {design_label(v, self.model)}", camp) for (n, v), (camp, _) in self.results.items()]
        return [doc.heading(self.title), doc.p(
            f"The real controller (its QP solver, its tolerances) in closed loop with the linear "
            f"model from {self.samples} start states per subsystem, uniform (hit-and-run) in the "
            f"computed feasible set, {self.steps} steps each. At every step: feasibility, x ∈ X, "
            f"u ∈ U, V(x⁺) − V(x) ≤ −l(x, u) and V(x⁺) ≤ V(x) (V the optimal cost, relative "
            f"tolerance {num(camp0.settings.get('lyapunov_tol'))}); convergence: "
            f"{esc(criterion_text(camp0.settings, Ts0, self.entries))}. A campaign is a sampled "
            "test, not a proof. " + CAMPAIGN_TABLE_NOTE),
            campaign_table(doc, rows)]
