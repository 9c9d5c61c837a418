"""Forward selection of effects (issue 22 item 1).

Start from the nominal fit. Each round fits every admissible remaining effect *jointly* with the
effects already chosen, starting from the parent model's optimum (the effect's gains at zero, or
its transform at its null value, reproduce the parent: the joint fit can only lower the
identification residual), refuses the degenerate ones (problem.degenerate, against the parent),
and lets decision.choose add one; at most decision.MAX_EFFECTS. A candidate that ends at a search
bound is refitted once within its physical bound (EffectFit.bounds) before it is judged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import decision
from ...effects import fit_candidates
from ...effects._fit import EffectFit
from .problem import Fit, Problem, _cancellation, degenerate


def score(f: Fit, rejected: str = "") -> decision.Score:
    """A fit's numbers for the decision (its validation RSS, samples and parameters added)."""
    flexible = bool(f.spec and f.spec[-1].flexible)
    return decision.Score(f.effect, f.rss_val, f.n_val, f.k_added, rejected, flexible)


def fit_effect(pb: Problem, parent: Fit, eff: EffectFit) -> Fit:
    """``parent`` plus ``eff``, fitted jointly from the parent's optimum (EffectFit.guess); at a
    search bound, refitted once within the physical bound."""
    spec = parent.spec + (eff,)
    b = eff.bounds(pb, parent)
    lo, hi = np.r_[parent.lo, b.lo], np.r_[parent.hi, b.hi]
    starts = eff.guess(pb, parent, b)[:eff.refine]      # first: an effect may size itself from the data
    k_added = parent.k_added + eff.k_added(pb)
    opts = dict(k_added=k_added, max_nfev=eff.max_nfev, stage_first=eff.stage_first, hold_rate=eff.hold_rate,
                own_from=len(parent.nl))

    def extra_of(ex: dict) -> dict:
        return dict(parent.extra, **({eff.name: ex} if ex else {}))

    fits = [pb.fit(spec, s, lo, hi, extra=extra_of(ex), **opts) for s, ex in starts]
    f = min(fits, key=pb.sse_ident)
    labels = [p.label for p in eff.nl_params(pb)]
    at = pb.at_bounds(f, only=set(labels))
    if at:
        k = len(parent.nl)
        lo2, hi2, widened = lo.copy(), hi.copy(), []
        for j, lab in enumerate(labels):
            if lab not in at:
                continue
            if "lower" in at[lab] and b.phys_lo[j] < b.lo[j]:
                lo2[k + j] = b.phys_lo[j]
                widened.append(f"{lab} {at[lab]}: lower bound widened to the physical {_val(eff, j, pb, b.phys_lo[j])}")
            elif "upper" in at[lab] and b.phys_hi[j] > b.hi[j]:
                hi2[k + j] = b.phys_hi[j]
                widened.append(f"{lab} {at[lab]}: upper bound widened to the physical {_val(eff, j, pb, b.phys_hi[j])}")
        if widened:
            f2 = pb.fit(spec, f.nl, lo2, hi2, extra=f.extra, **opts)
            if pb.sse_ident(f2) <= pb.sse_ident(f):
                f = f2
            f.notes.append("refitted once: " + "; ".join(widened))
    if pb.sse_ident(f) > pb.sse_ident(parent) and not _has_columns(pb, eff):
        # an effect that changes the model itself (a drive path, a charge width) reaches its parent only in
        # a limit (no lag, no rate term): there the candidate *is* the parent, at the bound of the effect
        f = _at_null(pb, parent, eff, spec, b, lo, hi, k_added)
    return f


def _has_columns(pb: Problem, eff: EffectFit) -> bool:
    return bool(eff.shared_names(pb) or eff.own_names(pb) or eff.sparse_names(pb))


def _at_null(pb: Problem, parent: Fit, eff: EffectFit, spec, b, lo, hi, k_added: int) -> Fit:
    """The parent model as a fit of ``spec``: the effect at the bound where it vanishes (its lower one)."""
    nl = np.r_[parent.nl, b.lo]
    f = Fit(eff.name, dict(parent.params, **eff.params(pb, b.lo, {})), dict(parent.coef), parent.model,
            parent.rss_val, parent.rms_val, parent.n_val, k_added, nl=nl, lo=lo, hi=hi, extra=dict(parent.extra),
            spec=spec, rss_fit=parent.rss_fit, n_fit=parent.n_fit)
    f.bic = decision.bic(f.rss_val, f.n_val, k_added)
    f.notes.append("its fit ended above the parent's residual: the effect at the bound where it vanishes")
    return f


def _val(eff: EffectFit, j: int, pb: Problem, v: float) -> str:
    return f"{float(np.exp(v)) if eff.nl_params(pb)[j].log else v:.4g}"


@dataclass
class Round:
    """One round of the selection: the parent, every candidate fitted (and those refused before a
    fit, with why), the decision's step."""

    parent: Fit
    fits: list[Fit]
    rejected: dict[str, str]
    step: decision.Step

    def as_dict(self) -> dict:
        fitted = {f.effect: f for f in self.fits}
        rows = []
        for name in list(fitted) + [n for n in self.rejected if n not in fitted]:
            f = fitted.get(name)
            rows.append({"effect": name, "bic_gain": self.step.gains.get(name),
                         "excess_share": self.step.shares.get(name),
                         "residual_rms": f.rms_val if f is not None else None,
                         "rejected": self.rejected.get(name, ""), "notes": list(f.notes) if f is not None else []})
        return {"parent": self.parent.effects, "parent_residual_rms": self.parent.rms_val, "candidates": rows,
                "chosen": self.step.chosen, "reason": self.step.reason}


@dataclass
class Selection:
    """The path: the fits chosen in order (``path[0]`` the nominal fit) and every round."""

    path: list[Fit]
    rounds: list[Round] = field(default_factory=list)

    @property
    def chosen(self) -> list[str]:
        return [f.effect for f in self.path[1:]]

    @property
    def final(self) -> Fit:
        return self.path[-1]

    @property
    def ambiguous(self) -> tuple[str, str] | None:
        return self.rounds[-1].step.ambiguous if self.rounds else None


def select(pb: Problem, nominal: Fit, noise: float, *, candidates: tuple[EffectFit, ...] | None = None,
           rescore: Callable[[Fit], None] | None = None, max_effects: int = decision.MAX_EFFECTS) -> Selection:
    """Forward selection from ``nominal`` (module docstring); ``rescore(fit)``: the long records'
    validation on every sample, applied to each candidate before it is judged."""
    sel = Selection([nominal])
    remaining = list(candidates if candidates is not None else fit_candidates())
    while len(sel.path) <= max_effects and remaining:
        parent = sel.path[-1]
        # the first round is always fitted (the report lists what each effect would buy); a later one only
        # when something is left over the noise floor
        if len(sel.path) > 1 and parent.rms_val <= decision.NOISE_FACTOR_NONE * noise:
            sel.rounds.append(Round(parent, [], {}, decision.choose(score(parent), [], noise)))
            break
        rejected: dict[str, str] = {}
        fits: list[Fit] = []
        basis = pb.tangent(parent)
        r_par, _, _ = _cancellation(pb, parent)
        for eff in remaining:
            why = eff.admissible(pb)
            if why:
                rejected[eff.name] = why
                continue
            f = fit_effect(pb, parent, eff)
            why = degenerate(pb, f, parent, basis, r_par)
            if rescore is not None:
                rescore(f)
            if why:
                rejected[eff.name] = why
            fits.append(f)
        scores = [score(f, rejected.get(f.effect, "")) for f in fits]
        step = decision.choose(score(parent), scores, noise)
        sel.rounds.append(Round(parent, fits, rejected, step))
        if step.chosen is None:
            break
        best = next(f for f in fits if f.effect == step.chosen)
        sel.path.append(best)
        remaining = [e for e in remaining if e.name != step.chosen]
    return sel
