"""Tracking over the range of references the design is meant for (seed Sec. 3.2)."""

from __future__ import annotations

from functools import partial

import numpy as np

from mpcverify.campaign import CampaignSpec, initial_states, run_campaign
from mpcverify.terminal import check_reference_range, check_terminal_ingredients

from .base import Context, Explanation, Section, register
from .campaigns import CAMPAIGN_EXPLANATIONS, campaign_table, make_linear_plant
from .layout import esc, num


def make_tracking(name, Q, R, N, Xf=None):
    """The tracking MPC of subsystem ``name``; ``Xf``: its terminal set when already computed
    (the LQR maximal invariant set the controller would compute itself), so the campaigns'
    workers do not compute it again for every chunk."""
    from controllers.mpc import TrackingMPC
    from controllers.quadcopter import SUBSYSTEMS, Quadcopter

    sub = next(s for s in SUBSYSTEMS if s.name == name)
    return TrackingMPC(Quadcopter().subsystem(name), Q, R, N, output=sub.output,
                       **({} if Xf is None else {"terminal_set": Xf}))


@register
class ReferenceRange(Section):
    key = "reference_range"
    title = "Tracking over the range of references"
    order = 75
    models = ("quadcopter",)
    explanations = {
        "tracking.reference_range": Explanation(
            "every reference of the range has an admissible target (x_s + Xf ⊆ X, u_s − K Xf ⊆ U)",
            "distance of the range's end to the admissible interval (output units)",
            "some references of the range cannot be tracked with the shifted terminal ingredients",
            "narrow the reference range or recompute Xf for the shifted constraints"),
        **{k: v for k, v in CAMPAIGN_EXPLANATIONS.items()},
    }

    def compute(self, ctx: Context) -> None:
        from controllers.quadcopter import SUBSYSTEMS

        qc = ctx.config.quadcopter
        specs = {s.name: s for s in ctx.config.subsystems}
        n = ctx.samples_for(qc.range_quick_samples if ctx.quick else qc.range_samples)
        count = qc.range_quick_references if ctx.quick else qc.range_references
        self.samples, self.steps, self.count = n, qc.range_steps, count
        self.campaigns, self.targets, self.ranges = [], [], qc.ranges
        for sub in SUBSYSTEMS:
            Q, R, N = qc.tracking_tuning()[sub.name]
            ctrl = make_tracking(sub.name, Q, R, N)
            mpc = ctrl.mpc
            spec = specs.get(sub.name)
            names = spec.state_names if spec else ctrl.system.state_names
            units = spec.state_units if spec else ()
            lo, hi = qc.ranges[sub.name]
            C = np.zeros((1, ctrl.system.n))
            C[0, sub.output] = 1.0
            self.add(check_reference_range(ctrl.system, mpc.K, mpc.Xf, C, lo, hi, name=sub.name),
                     design="tracking", names=names, units=units)
            for r in np.linspace(lo, hi, count):
                xs, us, exact = ctrl.target(r)
                case = f"r={r:.4g}"
                self.targets.append({"subsystem": sub.name, "reference": float(r), "x_s": xs,
                                     "u_s": us, "exact": exact})
                cert = check_terminal_ingredients(ctrl.system, mpc.Q, mpc.R, mpc.K, mpc.P, mpc.Xf,
                                                  target=(xs, us), name=sub.name)
                self.add_all([c for c in cert if not c.id.startswith("stage_cost")],
                             design="tracking", case=case, names=names, units=units,
                             reference=float(r), target_exact=exact)
                X0 = initial_states(mpc.Xf.translate(xs), n, seed=ctx.seed)
                spec_c = CampaignSpec(partial(make_tracking, sub.name, Q, R, N, mpc.Xf),
                                      partial(make_linear_plant, ctrl.system), ctrl.system.X,
                                      ctrl.system.U, steps=qc.range_steps, target=(xs, us),
                                      reference=float(r), name=f"{sub.name}/tracking {case}")
                camp = run_campaign(spec_c, X0, workers=ctx.workers, scheduler=ctx.scheduler,
                                    chunk_size=max(4, n // 4))
                self.add_all(camp.checks(sub.name), design="tracking", case=case, names=names,
                             units=units, reference=float(r))
                self.campaigns.append((sub.name, float(r), camp))

    def data(self) -> dict:
        return {"ranges": {k: list(v) for k, v in self.ranges.items()}, "targets": self.targets,
                "campaigns": [{"subsystem": s, "reference": r, **c.to_dict()}
                              for s, r, c in self.campaigns]}

    def flowables(self, doc) -> list:
        ranges = ", ".join(f"{k} ∈ [{num(a)}, {num(b)}]" for k, (a, b) in self.ranges.items())
        return [doc.heading(self.title), doc.p(
            f"The tracking controllers (seed Table 2) over the references they are meant for "
            f"({esc(ranges)}): the set of admissible targets is computed exactly (x_s + Xf ⊆ X, "
            f"u_s − K Xf ⊆ U) and its output range compared with the reference range; at "
            f"{self.count} evenly spaced references the shifted certificate (set x_s + Xf, law "
            f"u = u_s − K(x − x_s)) is checked and a campaign of {self.samples} start states "
            f"uniform on x_s + Xf runs {self.steps} steps."),
            campaign_table(doc, [(f"{s}: r = {num(r)}", c) for s, r, c in self.campaigns])]
