"""Which design does hold on the nonlinear plant: the robust (constraint-tightening) design,
certified over a stated region against the rigorous bound of the decomposition's mismatch, beside
the nominal merged design, and the price (reach from rest, settling)."""

from __future__ import annotations

import numpy as np

from mpcverify.campaign import clopper_pearson_upper

from .base import Context, Explanation, Section, register
from .campaigns import CAMPAIGN_EXPLANATIONS, CAMPAIGN_TABLE_NOTE, campaign_table, criterion_text
from .layout import esc, markup, named_vector, num

#: Campaign criteria the robust certificate claims in its region (the others it does not:
#: with a persistent disturbance the state converges to a neighbourhood, not to the target).
CERTIFIED_CRITERIA = ("initial_feasibility", "recursive_feasibility", "state_constraints",
                      "input_constraints")


def _reach(solve, n: int, output: int, hi: float = 50.0) -> float:
    """Largest offset ``r`` of the output from rest with a feasible problem (bisection)."""
    lo = 0.0
    x = np.zeros(n)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        x[output] = mid
        lo, hi = (mid, hi) if solve(x).feasible else (lo, mid)
    return lo


def _fly(ctrl, quad, x0, steps):
    """Closed loop on the nonlinear plant (batched RK4, one row: the campaigns' path);
    ``(trajectory, step at which the problem became infeasible or None)``."""
    x = np.asarray(x0, float)
    X = [x]
    for k in range(steps):
        r = ctrl.solve_many(x[None])[0]
        if not r.feasible:
            return np.array(X), k
        x = quad.step_many(x[None], np.asarray(r.u, float)[None])[0]
        X.append(x)
    return np.array(X), None


def _closest_limit(x, lo, hi):
    """``(index, value, bound)`` of the bounded coordinate of ``x`` nearest (or beyond) its
    bound, relative to the bound."""
    best = None
    for i in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)).tolist():
        for b in (lo[i], hi[i]):
            if np.isfinite(b) and b != 0:
                rel = (b - x[i]) / abs(b) if b > 0 else (x[i] - b) / abs(b)
                if best is None or rel < best[0]:
                    best = (rel, i, float(x[i]), float(b))
    return None if best is None else best[1:]


def _settling(y: np.ndarray, Ts: float, band: float = 0.05) -> float:
    """Last time the output is outside ``band·|y_0|`` of the target 0 (s); inf if it ends outside."""
    thr = band * max(abs(float(y[0])), 1e-12)
    out = np.flatnonzero(np.abs(y) > thr)
    if len(out) == 0:
        return 0.0
    if out[-1] == len(y) - 1:
        return float("inf")
    return float((out[-1] + 1) * Ts)


EXPLANATIONS = {
    "mismatch.covered": Explanation(
        "W_i contains the rigorous bound of the subsystem's model mismatch over the region",
        "slack of W's rows", "the robust design is certified against a disturbance smaller than what "
        "the nonlinear plant does", "use the rigorous bound as W"),
    "tightening.stable": Explanation("the ancillary gain stabilizes the subsystem", "1 − spectral radius"),
    "tightening.state_sets": Explanation(
        "tightened state sets nest by the disturbance effect (recursive feasibility)", "slack of the rows",
        "feasibility may be lost under a disturbance in W", ""),
    "tightening.input_sets": Explanation(
        "tightened input sets nest by the disturbance effect", "slack of the rows",
        "feasibility may be lost under a disturbance in W", ""),
    "tightening.terminal_rpi": Explanation(
        "terminal set robustly invariant (A_K X_f ⊕ A_K^N W ⊆ X_f)", "slack of the rows",
        "the shifted candidate leaves the terminal set", ""),
    "tightening.terminal_admissible": Explanation(
        "terminal set inside the last tightened sets", "slack of the rows", "", ""),
    "region.closure": Explanation(
        "the guaranteed constraints keep the plant in the region of the mismatch bound",
        "distance to the region's bounds", "the mismatch bound may stop applying along a trajectory",
        "add the region's bounds to the subsystems' constraints"),
    "region.rotors": Explanation(
        "rotor commands stay inside their limits over the region", "command units",
        "the saturated plant differs from the smooth model the bound is computed on",
        "smaller input boxes"),
}


def _robust_consequence(criterion: str, generic: str) -> str:
    """What a failure of a campaign criterion means for the robust design's certificate."""
    if criterion == "initial_feasibility":
        return ("the robust MPCs have no solution at these start states: they lie outside the "
                "certified region (the region the robust design gives up; a finding about its "
                "size, not a contradiction)")
    if criterion in CERTIFIED_CRITERIA:
        return (generic + " from a start state where the robust MPCs were feasible, i.e. in the "
                "certified region: this contradicts the certificate")
    return generic + " (not part of the certificate's claim)"


@register
class RobustDesign(Section):
    key = "robust_design"
    title = "Which design holds on the nonlinear plant: robust constraint tightening"
    order = 97
    models = ("quadcopter",)
    explanations = {**EXPLANATIONS, **{k.replace("campaign.", "robust_campaign."): Explanation(
        v.title.replace("campaign:", "robust design on the nonlinear plant:"), v.margin_units,
        _robust_consequence(k.split(".", 1)[1], v.consequence), "")
        for k, v in CAMPAIGN_EXPLANATIONS.items()}}

    @classmethod
    def applies(cls, cfg):
        ok, why = super().applies(cfg)
        if ok and {s.name for s in cfg.subsystems} != {"x", "y", "z", "yaw"}:
            return False, "needs all four subsystems x, y, z, yaw in the config"
        return ok, why

    def compute(self, ctx: Context) -> None:
        from controllers.mismatch import RegionSpec
        from controllers.mpc import LinearMPC
        from controllers.nonlinear_campaigns import robust_campaign, robust_sampling_box
        from controllers.quadcopter import SUBSYSTEMS, Quadcopter
        from controllers.simulation import MergedController, regulator_controllers
        from controllers.tube import ROBUST_TUNING, TighteningMPC, robust_design

        qc = ctx.config.quadcopter
        quad = Quadcopter()
        self.Ts = quad.p.Ts
        self.names, self.units = tuple(qc.state_names), tuple(qc.state_units)
        self.sub_labels = {s.name: ([self.names[i] for i in s.states], [self.units[i] for i in s.states])
                           for s in SUBSYSTEMS}
        self.spec = spec = RegionSpec()
        self.max_boxes = 200 if ctx.quick else 2000
        rd = robust_design(quad, spec, max_boxes=self.max_boxes, samples=50 if ctx.quick else 300)
        self.rd = rd
        for c in rd.checks:
            names, units = self.sub_labels.get(c.subsystem, (self.names, self.units))
            self.add(c, design="robust", names=names, units=units,
                     labels={"point": (self.names + ("v_x", "v_y", "v_z", "v_yaw"),
                                       self.units + ("",) * 4)})
        # the campaigns on the nonlinear plant: the certified region, and a larger one
        n = ctx.samples_for(qc.campaign_quick_samples if ctx.quick else qc.campaign_samples)
        steps = qc.campaign_quick_steps if ctx.quick else qc.campaign_steps
        self.samples, self.steps, self.larger_scale = n, steps, 1.5
        labels = dict(names=self.names, units=self.units, input_names=qc.input_names,
                      input_units=qc.input_units)
        self.campaigns = {}
        for region in ("certified", "larger"):
            camp = robust_campaign(rd, n, region=region, steps=steps, seed=ctx.seed,
                                   workers=ctx.workers, scheduler=ctx.scheduler,
                                   progress=ctx.progress, chunk_size=max(4, -(-n // 8)),
                                   scale=self.larger_scale)
            self.campaigns[region] = camp
            for c in camp.checks("quadcopter"):
                self.add(c, assumption=c.id.replace("campaign.", "robust_campaign."), design="robust",
                         case=None if region == "certified" else "larger_region", **labels)
        # the price: reach from rest, share of the sampling box that is feasible, settling
        tuning = {s.name: (s.Q, s.R, s.N) for s in ctx.config.subsystems}
        subs = quad.subsystems()
        lo, hi = robust_sampling_box(rd)
        self.box = (lo, hi)
        rng = np.random.default_rng(ctx.seed + 101)
        self.share_samples = m = 400 if ctx.quick else 4000
        self.price = []
        for s in SUBSYSTEMS:
            nominal = LinearMPC(subs[s.name], *tuning[s.name], terminal_cost="textbook")
            robust = TighteningMPC(rd.designs[s.name], s.output)
            idx = list(s.states)
            cand = rng.uniform(lo[idx], hi[idx], (m, len(idx)))
            shares = [sum(r.feasible for r in c.solve_many(cand)) for c in (nominal, robust)]
            self.price.append({
                "subsystem": s.name, "output": self.names[s.states[s.output]],
                "output_unit": self.units[s.states[s.output]],
                "reach_nominal": _reach(nominal.solve, subs[s.name].n, s.output),
                "reach_robust": _reach(robust.solve, subs[s.name].n, s.output),
                "feasible_nominal": int(shares[0]), "feasible_robust": int(shares[1]),
                "candidates": m})
        x0 = np.zeros(12)
        x0[[9, 10, 11]] = 2.0
        x0[5] = np.pi / 4
        self.task_x0 = x0
        nominal_ctrl = MergedController(quad, regulator_controllers(quad, "textbook", tuning))
        flights = {"nominal (corrected regulators)": nominal_ctrl, "robust": rd.controller(quad)}
        self.flights = {}
        for name, ctrl in flights.items():
            traj, lost = _fly(ctrl, quad, x0, int(round(15.0 / quad.p.Ts)))
            settle = {s.name: _settling(traj[:, s.states[s.output]], quad.p.Ts) for s in SUBSYSTEMS}
            self.flights[name] = {"lost_feasibility_at_step": lost, "settling_s": settle,
                                  "max_tilt": float(np.max(np.abs(traj[:, [3, 4]]))),
                                  "max_yaw_rate": float(np.max(np.abs(traj[:, 2])))}
        self.tuning = ROBUST_TUNING
        self.nominal_failure = self._nominal_counterexample(ctx, quad, nominal_ctrl, x0)

    def _nominal_counterexample(self, ctx, quad, ctrl, task_x0) -> dict | None:
        """The nominal merged design failing on the nonlinear plant, as a replayable record:
        the first recursive-feasibility or state-constraint counterexample of the nonlinear
        campaigns (textbook design, terminal sets), else the seed task's flight; replayed here
        on the campaigns' plant to name the subsystem whose problem fails and the constraint
        nearest its limit."""
        from controllers.quadcopter import SUBSYSTEMS
        from controllers.simulation import quad_constraint_sets, quad_state_bounds

        source, x0 = None, None
        nl = ctx.results.get("nonlinear_campaigns")
        wanted = ("nonlinear_campaign.recursive_feasibility", "nonlinear_campaign.state_constraints")
        for e in (nl.entries if nl is not None else []):
            if e.design == "textbook" and e.case is None and e.verdict == "fail" \
                    and e.assumption in wanted and e.check.counterexample:
                cex = e.check.counterexample
                crit = e.assumption.split(".", 1)[1].replace("_", " ")
                source = ("nonlinear campaign of the corrected regulators from the product of "
                          f"their terminal sets ({e.check.details.get('failures')} of "
                          f"{e.check.details.get('trajectories')} trajectories fail {crit})")
                x0, check_id = np.asarray(cex["initial_state"], float), e.check.id
                break
        if x0 is None:
            source, x0, check_id = "the seed task flown by the corrected regulators", task_x0, None
        traj, lost = _fly(ctrl, quad, x0, self.steps)
        X, _ = quad_constraint_sets(quad)
        lo, hi = quad_state_bounds()
        outside = [k for k, x in enumerate(traj) if not X.contains(x)]
        if lost is None and not outside:
            return None
        step = outside[0] if outside and (lost is None or outside[0] <= lost) else lost
        x = traj[step]
        infeasible = [s.name for s in SUBSYSTEMS
                      if not ctrl.controllers[s.name].solve(x[list(s.states)]).feasible]
        problems = ("the " + ", ".join(infeasible) + " problem"
                    + ("s are" if len(infeasible) > 1 else " is") + " infeasible") if infeasible else ""
        if outside and outside[0] == step:
            what = "the state leaves the constraints" + (f"; {problems} there" if problems else "")
        else:
            what = problems
        i, value, bound = _closest_limit(traj[step], lo, hi)
        return {"source": source, "check_id": check_id, "initial_state": x0.tolist(), "step": int(step),
                "time_s": float(step * quad.p.Ts), "failure": what, "infeasible_subsystems": infeasible,
                "state": traj[step].tolist(), "closest_constraint": {"state": self.names[i], "value": value,
                                                                     "limit": bound, "unit": self.units[i]},
                "tilt_history": np.abs(traj[:step + 1, [3, 4]]).max(axis=1).tolist()}

    def data(self) -> dict:
        mb = self.rd.mismatch
        return {
            "region": self.spec.region().describe(),
            "mismatch": {"lower": mb.lower, "upper": mb.upper, "sampled_lower": mb.sampled_lower,
                         "sampled_upper": mb.sampled_upper, "remainder": mb.remainder,
                         "invariant_coordinates": list(mb.invariant), "taylor_order": mb.order,
                         "boxes": mb.boxes, "converged": mb.converged},
            "tightened": {k: {"X_N": d.X_k[-1].to_dict(), "U_N": d.U_k[-1].to_dict(),
                              "K": d.K, "N": d.N} for k, d in self.rd.designs.items()},
            "campaigns": {region: camp.to_dict() for region, camp in self.campaigns.items()},
            "sampling_box": {"lower": self.box[0], "upper": self.box[1]},
            "price": self.price,
            "seed_task_flights": self.flights,
            "nominal_counterexample": self.nominal_failure,
        }

    def _named(self, i: int) -> str:
        u = self.units[i]
        return f"{self.names[i]} [{u}]" if u else self.names[i]

    def flowables(self, doc) -> list:
        from controllers.quadcopter import SUBSYSTEMS

        mb = self.rd.mismatch
        out = [doc.heading(self.title)]
        out.append(doc.p(
            "The decomposition assumes four independent linear subsystems. On the 12-state plant each "
            "subsystem moves by x⁺ = A x + B v + w, where w collects what the linear models leave out "
            "(gyroscopic coupling, the thrust acting through the tilt, cos α cos β − 1). Over the "
            "region R below, w is bounded <b>rigorously</b> (validated Taylor step of the exact flow "
            f"of order {mb.order} with its Lagrange remainder over an a priori enclosure; "
            "branch-and-bound on the mean-value and second-order interval forms, "
            f"{mb.boxes} boxes), and by sampling with the tight-tolerance simulator beside it. "
            "Heading, velocities and positions were shown (exactly) not to affect w, so R leaves "
            "them free. Each subsystem then runs a constraint-tightening MPC (Chisci, Rossiter &amp; "
            "Zappa 2001) against its W_i: predictions u_k = −K x_k + c_k from the measured state, "
            "constraints tightened by W ⊕ A_K W ⊕ … along the horizon, a robustly invariant terminal "
            "set. The certificate's checks (findings page / appendix) prove: for every w ∈ W_i the "
            "problem stays feasible and x_i ∈ X_i, v_i ∈ U_i; these sets are R's bounds, so the "
            "state stays in R and the mismatch bound keeps applying (region.closure)."))
        bounds = "; ".join(f"{esc(self.names[i])} ∈ [{num(a)}, {num(b)}] {esc(self.units[i])}"
                           for i, (a, b) in self.spec.state_bounds().items())
        free = ", ".join(esc(self.names[i]) for i in range(12) if i not in self.spec.state_bounds())
        out.append(doc.p(f"<b>Region R</b>: {bounds}; subsystem inputs (rotor-command units) "
                         + esc(", ".join(f"v_{k} ∈ [{num(a)}, {num(b)}]" for k, (a, b)
                                         in self.spec.input_bounds))
                         + f"; free: {free}. <b>Certified region</b>: every 12-state whose four "
                         "subsystem parts are feasible for their robust MPCs."))
        rows = [["state", "W rigorous lower", "W rigorous upper", "sampled lower", "sampled upper",
                 "Taylor remainder"]]
        for i in range(12):
            rows.append([self._named(i), num(mb.lower[i]), num(mb.upper[i]), num(mb.sampled_lower[i]),
                         num(mb.sampled_upper[i]), num(mb.remainder[i])])
        out.append(doc.table(rows, [2, 3, 3, 3, 3, 3]))
        rows = [["subsystem", "K (u = −K x + c)", "N", "X_N (tightened, last step)", "U_N"]]
        for s in SUBSYSTEMS:
            d = self.rd.designs[s.name]
            names, units = self.sub_labels[s.name]
            G, g = d.X_k[-1].inequalities()
            big = [(int(np.argmax(np.abs(r))), b) for r, b in zip(G, g) if np.max(r) > 0.5]
            xs = ", ".join(f"|{names[j]}| ≤ {num(b)} {units[j]}" for j, b in big) or "—"
            ulo, uhi = d.U_k[-1].bounding_box()
            rows.append([s.name, doc.matrix(d.K) + " (states " + ", ".join(names) + ")", str(d.N), xs,
                         f"[{num(ulo[0])}, {num(uhi[0])}]"])
        out.append(doc.table(rows, [1.2, 5, 0.8, 5, 2.5]))
        out += self._campaign_flowables(doc)
        out += self._counterexample_flowables(doc)
        out += self._price_flowables(doc)
        out.append(doc.p(
            "Not covered: the simulator's own integration error (RK4, 8 sub-steps, below 1e-8 per step, "
            "orders of magnitude below W); sensor noise; reference tracking beyond shifting the "
            "position/heading set point (allowed because no constraint involves those coordinates)."))
        return out

    def _campaign_flowables(self, doc) -> list:
        cert, larger = self.campaigns["certified"], self.campaigns["larger"]
        hi = self.box[1]
        free = ", ".join(f"|{esc(self.names[i])}| ≤ {num(hi[i])} {esc(self.units[i])}"
                         for i in range(12) if i not in self.spec.state_bounds())
        claimed = CERTIFIED_CRITERIA[1:]   # initial feasibility is the region's definition
        nfail = sum(cert.failures.get(c, 0) for c in CERTIFIED_CRITERIA)
        nfail_larger = sum(larger.failures.get(c, 0) for c in claimed)
        gave_up = larger.failures.get("initial_feasibility", 0)
        flown = larger.trajectories - gave_up
        if nfail == 0 and nfail_larger == 0:
            bound = clopper_pearson_upper(0, cert.trajectories)
            claim = (f"<b>0 failures</b> of what the certificate claims (feasibility, state and "
                     f"input constraints) in the {cert.trajectories} trajectories from the certified "
                     f"region: each failure probability ≤ {num(bound, 2)} (one-sided 95 % "
                     f"Clopper–Pearson); none either among the {flown} feasible start states of the "
                     f"larger region. The robust design has no answer at {gave_up} of the larger "
                     f"region's {larger.trajectories} start states.")
        else:
            claim = (f"<b>{nfail + nfail_larger} failures of what the certificate claims from start "
                     "states in the certified region: this contradicts the certificate</b> "
                     "(counterexamples on the findings page).")
        return [doc.p(
            f"<b>On the nonlinear plant</b> (RK4, 8 sub-steps, {self.steps} steps of {num(self.Ts)} s, "
            f"lockstep): {cert.trajectories} start states uniform on the <b>certified region</b> "
            f"(rejection sampling: each subsystem part uniform on the box of R's bounds and {free}, "
            "kept when its robust MPC is feasible), and "
            f"{larger.trajectories} uniform on the <b>larger region</b>: that box with every "
            f"half-width × {num(self.larger_scale)}, within the plant's tilt limit. The certificate "
            "covers exactly the start states from which all four robust MPCs are feasible; about "
            "the rest of the larger region it says nothing: there the campaign counts the start "
            "states the robust design has no answer for (initial infeasibility, the region it gives "
            "up: a finding about its size, not a contradiction), and flies the feasible ones like "
            "the certified ones (a failure of theirs would contradict the certificate). "
            + claim + " Convergence is not part of the claim "
            "(a persistent disturbance keeps the state near, not at, the target); criterion: "
            f"{esc(criterion_text(cert.settings, self.Ts, self.entries))}."),
            campaign_table(doc, [("robust, certified region", cert),
                                 (f"robust, larger region (box × {num(self.larger_scale)}; "
                                  "certified only where feasible)", larger)]),
            doc.p(CAMPAIGN_TABLE_NOTE, doc.small)]

    def _counterexample_flowables(self, doc) -> list:
        f = self.nominal_failure
        if not f:
            return [doc.p("<b>Nominal merged design</b>: no failure found on the nonlinear plant in "
                          "this run (the nonlinear-campaign section did not run or found none).")]
        c = f["closest_constraint"]
        unit = f" {c['unit']}" if c["unit"] else ""
        tilt = ", ".join(num(t, 5) for t in f["tilt_history"])
        rows = [["", "nominal merged design (corrected regulators) on the nonlinear plant"],
                ["found by", f["source"]],
                ["start state", named_vector(f["initial_state"], self.names, self.units, digits=6)],
                ["fails at", f"step {f['step']} (t = {num(f['time_s'])} s): {f['failure']}"],
                ["there", f"{c['state']} = {num(c['value'], 6)}{unit} against its limit "
                          f"{num(c['limit'])}{unit} (the constraint nearest its bound)"],
                ["max |tilt| per step (rad)", tilt],
                ["replay", markup("the start state above, the merged regulators of the config "
                                  "(<i>controllers.nonlinear_campaigns.merged_campaign_spec</i>), "
                                  "batched RK4 plant; JSON: robust_design.nominal_counterexample"
                                  + (f", check {esc(f['check_id'])}" if f["check_id"] else ""))]]
        return [doc.p("<b>Beside it, the nominal design fails</b>, with a counterexample a reader can "
                      "replay:"), doc.table(rows, [2.2, 12], header=True)]

    def _price_flowables(self, doc) -> list:
        rows = [["subsystem", "output", "reach from rest nominal", "reach from rest robust",
                 "feasible share of box, nominal", "feasible share of box, robust",
                 "settling on the seed task, nominal / robust (s)"]]
        nom, rob = self.flights["nominal (corrected regulators)"], self.flights["robust"]

        def settle(f, sub):
            lost = f["lost_feasibility_at_step"]
            return (f"— (infeasible at step {lost})" if lost is not None
                    else num(f["settling_s"][sub]))
        for p in self.price:
            u = f" {p['output_unit']}" if p["output_unit"] else ""
            m = p["candidates"]
            rows.append([p["subsystem"], p["output"], num(p["reach_nominal"]) + u, num(p["reach_robust"]) + u,
                         f"{num(100 * p['feasible_nominal'] / m, 3)} %",
                         f"{num(100 * p['feasible_robust'] / m, 3)} %",
                         f"{settle(nom, p['subsystem'])} / {settle(rob, p['subsystem'])}"])
        out = [doc.p(
            "<b>The price</b>, nominal (the corrected regulators) against robust, side by side: the "
            "largest output offset from rest with a feasible problem; the share of "
            f"{self.share_samples} states uniform on each subsystem's part of the sampling box "
            "(the box of the certified-region campaign) from which the problem is feasible, a "
            "sampled measure of the feasible region's size; and the settling of the seed task (x = y "
            "= z = 2 m, γ = 45° from rest) flown on the nonlinear plant for 15 s (last time outside "
            "5 % of the initial offset)."), doc.table(rows, [1.3, 1.2, 2, 2, 2, 2, 3])]
        rows = [["design", "feasibility lost at step", "settling x / y / z / yaw (s)", "max |tilt| (rad)",
                 "max |ωγ| (rad/s)"]]
        for name, f in self.flights.items():
            st = f["settling_s"]
            lost = f["lost_feasibility_at_step"]
            rows.append([name, "—" if lost is None else str(lost),
                         " / ".join(num(st[k]) for k in ("x", "y", "z", "yaw")), num(f["max_tilt"]),
                         num(f["max_yaw_rate"])])
        out.append(doc.table(rows, [3, 2, 4, 2, 2]))
        return out
