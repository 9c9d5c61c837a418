"""Forward selection of effects (issue 22 item 1).

Start from the nominal fit. Each round fits every admissible remaining effect *jointly* with the
effects already chosen, starting from the parent model's optimum (the effect's gains at zero, or
its transform at its null value, reproduce the parent: the joint fit can only lower the
identification residual), refuses the degenerate ones (problem.degenerate, against the parent),
and lets decision.choose add one; at most decision.MAX_EFFECTS. A candidate that ends at a search
bound is refitted once within its physical bound (EffectFit.bounds) before it is judged; a staged
candidate gets one full joint refinement after its staged fit. A joint fit that drives one of the
parent's parameters to a bound the parent was not at is refitted with the parent's parameters held
(the effect trades with that parameter; the parent's value stands).

Backward pass (issue 22, the blind set's creep false positives): when the flexible creep bank was
chosen, the selection is run again with the specific effects alone and the bank tried on top of them;
it stays only if it meets the rule there (decision.keeps_flexible). Then backward elimination on
every chosen effect (:func:`_prune`): each must meet the rule on top of the others refitted without it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import decision
from .antialias import AA_K
from .delay import DELAY_RANGE_SAMPLES
from .nuisance import refit_nuisances
from ...effects import fit_candidates
from ...effects._fit import EffectFit
from .problem import Fit, Problem, _cancellation, degenerate


def score(f: Fit, rejected: str = "") -> decision.Score:
    """A fit's numbers for the decision (its validation RSS, samples and parameters added)."""
    flexible = bool(f.spec and f.spec[-1].flexible)
    return decision.Score(f.effect, f.rss_val, f.n_val, f.k_added, rejected, flexible)


def fit_effect(pb: Problem, parent: Fit, eff: EffectFit) -> Fit:
    """``parent`` plus ``eff``, fitted jointly from the parent's optimum (EffectFit.guess); at a
    search bound, refitted once within the physical bound; with the record's nuisances refitted where
    the effect acts where they do (nuisance.refit_nuisances), from the better of that fit and a fresh
    one (:func:`_fit_fresh`); a fresh fit is also made, and the better kept, when the parent looks bent
    (:func:`_bent`)."""
    pb.use(parent)
    pb.anchor(parent, eff)
    f = _fit_effect(pb, parent, eff)
    pb.keep_data(f)      # a guess may choose the effect's structure (cross_coupling's orders): each fit keeps its own
    bent = _bent(pb, parent)
    if eff.refits_nuisances:
        fresh = _fit_fresh(pb, parent, eff, bent)
        pb.use(f)
        f = refit_nuisances(pb, parent, f, eff.max_nfev, fresh=fresh)
        # refitted within the search bounds at its own nuisances, it may end at one again (blindC dev2 rec02: a
        # 9.8 kHz mode at 0.5 fs, at the floor but at the 0.45 fs bound, refused): widened there as well
        f = _widened(pb, parent, eff, f, eff.bounds(pb, parent), _fit_options(pb, parent, eff))
        pb.keep_data(f)
    elif bent:
        g = _fit_fresh(pb, parent, eff, bent)
        if g is not None and g.bic < f.bic:
            g.notes.append(f"fitted from the first look's mechanics without the parent's delay and low-pass (the "
                           f"parent's {bent}): validation BIC {f.bic - g.bic:.1f} better than from the parent's optimum")
            f = g
    pb.use(f)
    return f


def _bent(pb: Problem, parent: Fit) -> str:
    """Why the parent's nominal part looks bent by what it lacks ("": it does not): a mechanics parameter
    (f1, zeta) at a bound of its physical range, or the u->x delay at the end of its range. blindC dev2
    rec01 (a rate-dependent loop driven at 0.1 f1): the nominal took the rate's lag into zeta = 2 (the
    bound; truth 0.17) and a delay of -1 sample; the rate term fitted from there left 4.7x the floor, from
    the first look's mechanics without the delay 1.02x, with f1 and zeta within 1 % of the generator's."""
    if pb.quasi_static:
        return ""
    labels = set(pb.labels(())[1:pb.k_nominal])
    at = pb.at_bounds(parent, only=labels)
    if at:
        return "; ".join(f"{k} {v}" for k, v in at.items())
    shift = parent.nuisance[1] / pb.fine
    if shift <= DELAY_RANGE_SAMPLES[0] or shift >= DELAY_RANGE_SAMPLES[1]:
        return f"delay {shift:g} samples at the end of its range"
    return ""


def _fit_fresh(pb: Problem, parent: Fit, eff: EffectFit, bent: str = "") -> Fit | None:
    """``parent`` plus ``eff`` fitted from its own guess at the parent's DAC convention with no delay and no
    low-pass, and (``bent``) from the first look's start of the nominal part (hysteresis rate at its scale,
    the first look's mechanics); None where that is the parent's own start. The parent's nuisances were
    fitted without the effect and took part of it: a strong second mode above the drive's band
    (blindC dev rec08, 5.6 kHz at 1.9 f1) read as a quarter-sample lead and a low-pass at 0.42 fs, from
    which the mode's search ended at its lower bound (15.3 nm left on a 2.72 nm floor, and an actuator
    lag named beside it); started without them it reached the generator's mode and the floor."""
    hold, shift, aa = parent.nuisance
    if pb.quasi_static or (shift == 0 and aa is None and not bent):
        return None
    nl = parent.nl.copy()
    if bent:
        nl[:pb.k_nominal] = pb.nominal_bounds()[0]
    # a delay at the end of its range: the latency is more than the timing's, and the DAC convention
    # (a hold is half a sample later) may have been chosen for the half sample it adds: both are started
    # (blindC dev3 rec10: u linear behind a 1.2-sample amplifier delay, read as held with a delay of 1)
    at_end = not DELAY_RANGE_SAMPLES[0] < shift / pb.fine < DELAY_RANGE_SAMPLES[1]
    best = None
    for h in ((hold, not hold) if at_end else (hold,)):
        pb.nuisance = (h, 0, None)
        free = dataclasses.replace(parent, nl=nl, k_added=parent.k_added - (AA_K if aa else 0), nuisance=pb.nuisance)
        g = _fit_effect(pb, free, eff)
        pb.keep_data(g)
        if best is None or g.bic < best.bic:
            best = g
    pb.nuisance = parent.nuisance
    return best


def _fit_effect(pb: Problem, parent: Fit, eff: EffectFit) -> Fit:
    spec = parent.spec + (eff,)
    b = eff.bounds(pb, parent)
    lo, hi = np.r_[parent.lo, b.lo], np.r_[parent.hi, b.hi]
    starts = eff.guess(pb, parent, b)[:eff.refine]      # first: an effect may size itself from the data
    opts = _fit_options(pb, parent, eff)
    k_added = opts["k_added"]

    def extra_of(ex: dict) -> dict:
        return dict(parent.extra, **({eff.name: ex} if ex else {}))

    fits = [pb.fit(spec, s, lo, hi, extra=extra_of(ex), **opts) for s, ex in starts]
    f = min(fits, key=pb.sse_ident)
    if eff.stage_first:
        # the staged fit refines the parent's parameters jointly for a few evaluations only: a large effect
        # (a pickup of 6x the noise) had biased them, and the next round's candidates all "gained" by
        # finishing that refit (issue 22: a second mode named after a pickup). One full joint refinement.
        f2 = pb.fit(spec, f.nl, lo, hi, extra=f.extra, **dict(opts, stage_first=False))
        if pb.sse_ident(f2) < pb.sse_ident(f):
            f = f2
    f = _widened(pb, parent, eff, f, b, opts)
    f = _held_parent(pb, parent, f, spec, lo, hi, opts)
    if pb.sse_ident(f) > pb.sse_ident(parent) and not _has_columns(pb, eff):
        # an effect that changes the model itself (a drive path, a charge width) reaches its parent only in
        # a limit (no lag, no rate term): there the candidate *is* the parent, at the bound of the effect
        f = _at_null(pb, parent, eff, spec, b, lo, hi, k_added)
    return f


def _fit_options(pb: Problem, parent: Fit, eff: EffectFit) -> dict:
    """Problem.fit's options for ``parent`` plus ``eff``."""
    return dict(k_added=parent.k_added + eff.k_added(pb), max_nfev=eff.max_nfev, stage_first=eff.stage_first,
                hold_rate=eff.hold_rate, own_from=len(parent.nl))


def _widened(pb: Problem, parent: Fit, eff: EffectFit, f: Fit, b, opts: dict) -> Fit:
    """``f`` refitted once with the bounds its effect's parameters ended at widened to their physical ones
    (EffectFit.bounds), where those lie beyond; kept if it fits the identification rows no worse."""
    labels = [p.label for p in eff.nl_params(pb)]
    at = pb.at_bounds(f, only=set(labels))
    if not at:
        return f
    k = len(parent.nl)
    lo2, hi2, widened = f.lo.copy(), f.hi.copy(), []
    for j, lab in enumerate(labels):
        if lab not in at:
            continue
        if "lower" in at[lab] and b.phys_lo[j] < lo2[k + j]:
            lo2[k + j] = b.phys_lo[j]
            widened.append(f"{lab} {at[lab]}: lower bound widened to the physical {_val(eff, j, pb, b.phys_lo[j])}")
        elif "upper" in at[lab] and b.phys_hi[j] > hi2[k + j]:
            hi2[k + j] = b.phys_hi[j]
            widened.append(f"{lab} {at[lab]}: upper bound widened to the physical {_val(eff, j, pb, b.phys_hi[j])}")
    if not widened:
        return f
    f2 = pb.fit(f.spec, f.nl, lo2, hi2, extra=f.extra, **dict(opts, k_added=f.k_added))
    if pb.sse_ident(f2) <= pb.sse_ident(f):
        f2.notes[:0] = list(f.notes)
        f = f2
    f.notes.append("refitted once: " + "; ".join(widened))
    return f


def _held_parent(pb: Problem, parent: Fit, f: Fit, spec, lo, hi, opts: dict) -> Fit:
    """``f`` refitted with the parent's parameters held at the parent's optimum when the joint fit drove
    one of them to a bound the parent was not at: the effect then trades with that parameter (a creep
    element as fast as the quasi-static lag pushed the lag to 0), which the data cannot split, so the
    parent's value stands and the effect is judged on what it adds to it (issue 22: the stack's creep
    was rejected for the lag at its bound and drift named in its place)."""
    k = len(parent.nl)
    own = set(pb.labels(parent.spec)[:k])
    moved = {lab: v for lab, v in pb.at_bounds(f, only=own).items() if lab not in pb.at_bounds(parent)}
    if not moved:
        return f
    nl0 = np.r_[parent.nl, f.nl[k:]]
    h = pb.fit(spec, nl0, lo, hi, extra=f.extra, **dict(opts, stage_first=False, hold_parent=True))
    lab, v = next(iter(moved.items()))
    h.notes.append(f"the parent's parameters held at its optimum: the joint fit drove {lab} to {v} (it trades "
                   "with the effect)")
    return h


def _has_columns(pb: Problem, eff: EffectFit) -> bool:
    return bool(eff.shared_names(pb) or eff.own_names(pb) or eff.sparse_names(pb))


def _at_null(pb: Problem, parent: Fit, eff: EffectFit, spec, b, lo, hi, k_added: int) -> Fit:
    """The parent model as a fit of ``spec``: the effect at the bound where it vanishes (its lower one)."""
    nl = np.r_[parent.nl, b.lo]
    f = Fit(eff.name, dict(parent.params, **eff.params(pb, b.lo, {})), dict(parent.coef), parent.model,
            parent.rss_val, parent.rms_val, parent.n_val, k_added, nl=nl, lo=lo, hi=hi, extra=dict(parent.extra),
            spec=spec, rss_fit=parent.rss_fit, n_fit=parent.n_fit, nuisance=parent.nuisance)
    f.bic = decision.bic(f.rss_val, f.n_val, k_added)
    f.notes.append("its fit ended above the parent's residual: the effect at the bound where it vanishes")
    return f


def _val(eff: EffectFit, j: int, pb: Problem, v: float) -> str:
    return f"{float(np.exp(v)) if eff.nl_params(pb)[j].log else v:.4g}"


@dataclass(frozen=True)
class Floor:
    """The noise floor the selection judged with [m]; ``of``: the first-round candidate whose residual
    gave it ("" : the nominal residual's), ``nominal``: the nominal residual's floor [m] then."""

    sigma: float
    of: str = ""
    nominal: float = float("nan")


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
    dropped: list[str] = field(default_factory=list)     # flexible banks the backward pass dropped
    superseded: list[Round] = field(default_factory=list)   # the rounds before a backward pass rebuilt the path
    floor: Floor | None = None    # the noise floor the rounds were judged with (select)

    @property
    def first_round(self) -> Round | None:
        """The forward selection's first round (every candidate fitted on the nominal model)."""
        rs = self.superseded or self.rounds
        return rs[0] if rs else None

    @property
    def history(self) -> list[Round]:
        """Every round in order: the superseded forward rounds, then those that built the path."""
        return self.superseded + self.rounds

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
           rescore: Callable[[Fit], None] | None = None, max_effects: int = decision.MAX_EFFECTS,
           floor_of: Callable[[Fit], float] | None = None) -> Selection:
    """Forward selection from ``nominal``, then the backward pass on the flexible banks (module
    docstring); ``rescore(fit)``: the long records' validation on every sample, applied to each
    candidate before it is judged.

    ``floor_of(fit)``: the noise floor [m] estimated on a fit's residual. Every estimator reads the
    noise plus what the model misses where it looks (a mode above the excited band in the band, drift
    between periods); no model removes x's noise. So after the first round is fitted, the floor is the
    lowest of ``noise`` (the nominal residual's) and the floors of the first-round candidates that are
    significant (BIC gain >= decision.BIC_MIN_GAIN), and every decision uses it (Selection.floor)."""
    remaining = list(candidates if candidates is not None else fit_candidates())
    first = None
    floor = Floor(noise)
    if floor_of is not None:
        fits, rejected = _fit_round(pb, nominal, remaining, rescore)
        sp = score(nominal)
        # only its fits are reused: _forward judges the round again on the floor found here
        first = Round(nominal, fits, rejected, decision.choose(sp, [], noise))
        for f in fits:
            if f.effect in rejected or decision.gain(sp, score(f)) < decision.BIC_MIN_GAIN:
                continue
            got = floor_of(f)
            if got < floor.sigma:
                floor = Floor(got, f.effect, noise)
    sel = Selection([nominal], floor=floor)
    _forward(pb, sel, list(remaining), floor.sigma, rescore, max_effects, reuse=first)
    sel = _backward(pb, sel, remaining, floor.sigma, rescore, max_effects)
    sel = _prune(pb, sel, remaining, floor.sigma, rescore, max_effects)
    sel.floor = floor
    pb.use(sel.final)   # the answer's columns (result, report) from the data it was fitted with
    return sel


def _forward(pb: Problem, sel: Selection, remaining: list[EffectFit], noise: float,
             rescore: Callable[[Fit], None] | None, max_effects: int, reuse: Round | None = None) -> None:
    """Add effects to ``sel`` (in place) from its last fit, one per round, from ``remaining`` (in place);
    ``reuse``: a round already fitted on the same parent (its fits of ``remaining`` are taken as they are)."""
    while len(sel.path) <= max_effects and remaining:
        parent = sel.path[-1]
        # the first round is always fitted (the report lists what each effect would buy); a later one only
        # when something is left over the noise floor
        if len(sel.path) > 1 and parent.rms_val <= decision.NOISE_FACTOR_NONE * noise:
            sel.rounds.append(Round(parent, [], {}, decision.choose(score(parent), [], noise)))
            break
        fits, rejected = _fit_round(pb, parent, remaining, rescore,
                                    reuse if reuse is not None and reuse.parent is parent else None)
        scores = [score(f, rejected.get(f.effect, "")) for f in fits]
        step = decision.choose(score(parent), scores, noise)
        sel.rounds.append(Round(parent, fits, rejected, step))
        if step.chosen is None:
            break
        best = next(f for f in fits if f.effect == step.chosen)
        sel.path.append(best)
        remaining[:] = [e for e in remaining if e.name != step.chosen]


def _fit_round(pb: Problem, parent: Fit, remaining: list[EffectFit], rescore: Callable[[Fit], None] | None,
               reuse: Round | None = None) -> tuple[list[Fit], dict[str, str]]:
    """Every admissible effect of ``remaining`` fitted on ``parent`` (``reuse``: a round on the same
    parent whose fits are taken as they are) and the refused ones with why."""
    rejected: dict[str, str] = {}
    fits: list[Fit] = []
    basis = r_par = None
    names = {e.name for e in remaining}
    if reuse is not None:
        fits = [f for f in reuse.fits if f.effect in names]
        rejected = {k: v for k, v in reuse.rejected.items() if k in names}
    for eff in remaining:
        if eff.name in rejected or any(f.effect == eff.name for f in fits):
            continue
        why = eff.admissible(pb)
        if why:
            rejected[eff.name] = why
            continue
        if basis is None:
            pb.use(parent)
            basis = pb.tangent(parent)
            r_par, _, _ = _cancellation(pb, parent)
        f = fit_effect(pb, parent, eff)
        why = degenerate(pb, f, parent, basis, r_par)
        if rescore is not None:
            rescore(f)
        if why:
            rejected[eff.name] = why
        fits.append(f)
    return fits, rejected


def _backward(pb: Problem, sel: Selection, candidates: list[EffectFit], noise: float,
              rescore: Callable[[Fit], None] | None, max_effects: int) -> Selection:
    """The backward pass on a chosen flexible bank (decision.keeps_flexible): the forward selection is
    run again with the specific effects alone (its first round reused: the same nominal parent), so a
    second mode or a rate term is tried jointly with the effects chosen before the bank can take its
    place; then the bank is tried on top of them. A bank that no longer meets the rule there (>= 30 %
    of the excess *left after* the specific effects) is dropped, and that selection is the answer;
    one that still does stays where the forward selection put it."""
    banks = [e for e in sel.final.spec if e.flexible]
    if not banks:
        return sel
    alt = Selection([sel.path[0]], superseded=list(sel.rounds))
    _forward(pb, alt, [e for e in candidates if not e.flexible], noise, rescore, max_effects,
             reuse=sel.rounds[0] if sel.rounds else None)
    for eff in banks:
        parent = alt.final
        f = _refit(pb, parent, eff, rescore)
        sp, sf = score(parent), score(f)
        if decision.keeps_flexible(sp, sf, noise):
            return sel
        alt.dropped.append(eff.name)
        alt.rounds.append(Round(parent, [f], {}, decision.dropped(
            eff.name, ' + '.join(alt.chosen) or 'the nominal model', sp, sf, noise)))
    return alt


def _prune(pb: Problem, sel: Selection, candidates: list[EffectFit], noise: float,
           rescore: Callable[[Fit], None] | None, max_effects: int) -> Selection:
    """Backward elimination on every chosen effect: each must meet the rule (decision.meets) on top of
    the others, refitted in their order without it (the answer's fit against theirs). A greedy first pick that the later ones make
    redundant (issue 22's stack: drift first, as neither creep nor the rate term alone took 30 % of
    the excess, then both) is dropped; the selection goes on forward from the others (without it)
    and the pass repeats. An effect stays when one of the others, refitted without it, is not admissible
    (:func:`_chain`): the answer never holds a fit a round would have rejected."""
    memo: dict[tuple, Fit] = {}    # every fit so far by its effects in order (each carries its data)
    for _ in range(max_effects):
        for rnd in sel.history:
            for f in rnd.fits:
                if f.effect not in rnd.rejected:
                    memo.setdefault(tuple(f.effects), f)
        for f in sel.path[1:]:
            memo.setdefault(tuple(f.effects), f)
        chosen = [f.spec[-1] for f in sel.path[1:]]
        if len(chosen) < 2:
            return sel
        for eff in chosen:
            alt = _chain(pb, sel, [o for o in chosen if o is not eff], noise, rescore, memo)
            if alt is None:
                # without eff another chosen effect is not admissible (blindC dev3 rec10: a second mode
                # at its search bound once the amplifier beside it was dropped became the answer alone):
                # eff stays
                continue
            parent = alt.final
            # the full model against the model without eff (the same set of effects as the answer, so
            # the answer's own fit: no refit of eff on top)
            sp, sf = score(parent), score(sel.final)
            if decision.meets(sp, sf, noise):
                continue
            alt.dropped.append(eff.name)
            alt.rounds.append(Round(parent, [], {}, decision.dropped(eff.name, ' + '.join(alt.chosen), sp, sf, noise)))
            left = [e for e in candidates if e.name not in alt.chosen and e.name not in alt.dropped + sel.dropped]
            _forward(pb, alt, left, noise, rescore, max_effects)
            sel = alt
            break
        else:
            return sel
    return sel


def _memo_fit(pb: Problem, memo: dict, parent: Fit, eff: EffectFit, rescore) -> Fit:
    key = tuple(parent.effects) + (eff.name,)
    if key not in memo:
        memo[key] = _refit(pb, parent, eff, rescore)
    return memo[key]


def _chain(pb: Problem, sel: Selection, effects: list[EffectFit], noise: float,
           rescore: Callable[[Fit], None] | None, memo: dict) -> Selection | None:
    """A selection of ``effects`` in this order from the nominal fit (fits already made reused), each
    step a round of its own; None when a step is not admissible on its parent (the rules of a round:
    problem.degenerate)."""
    alt = Selection([sel.path[0]], superseded=sel.history, dropped=list(sel.dropped))
    for eff in effects:
        parent = alt.final
        f = _memo_fit(pb, memo, parent, eff, rescore)
        pb.use(parent)
        basis, r_par = pb.tangent(parent), _cancellation(pb, parent)[0]
        pb.use(f)
        if degenerate(pb, f, parent, basis, r_par):
            return None
        sp, sf = score(parent), score(f)
        g, sh = decision.gain(sp, sf), decision.excess_share(sp.rms, sf.rms, noise)
        alt.rounds.append(Round(parent, [f], {}, decision.Step(
            eff.name, decision.added_reason(eff.name, sp.rms, sf.rms, g, sh, noise), {eff.name: g}, {eff.name: sh})))
        alt.path.append(f)
    return alt


def _refit(pb: Problem, parent: Fit, eff: EffectFit, rescore) -> Fit:
    f = fit_effect(pb, parent, eff)
    if rescore is not None:
        rescore(f)
    return f
