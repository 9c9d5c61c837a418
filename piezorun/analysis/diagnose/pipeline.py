"""``diagnose()``: the pipeline, stage by stage (each a function of this package)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable

import numpy as np

from .. import residual as rs
from ..diagnosis import AugmentedModel, Candidate, ChosenEffect, Diagnosis, RecordResidual
from ..frequency_response import FirstLook, first_look
from ..measured import MeasuredRun
from ..noise import noise_floor
from ..validation import settle_samples
from . import decision
from . import long as lg
from ...effects import fit_candidates
from .antialias import first_difference_sigma, fit_antialias, fit_image
from .delay import fit_delay, refit_delay
from .free_start import fit_free_start
from .restart import restart_rate
from .probe import STATIC
from .problem import (
    CACHE_BYTES, DYNAMIC, NM, NOMINAL, QUASI_STATIC, Fit, Problem, _concat_runs, _model_choice, _not_identified,
    current_fit, fit_nominal, stage_model, try_mechanics,
)
from .selection import Selection, fit_effect, score, select


def diagnose(*runs: MeasuredRun, fine: int = 4, start=None,
             progress: Callable[[int, int, str], None] | None = None) -> Diagnosis:
    """Diagnose one or several records of one unit: one set of unit parameters (per-record sensor
    offsets and initial hysteretic charge), up to decision.MAX_EFFECTS effects by forward selection.
    ``start`` is ignored (kept for callers of the earlier signature: the start values come from the
    data); ``progress(done, total, step)`` after each step."""
    if len(runs) == 1 and isinstance(runs[0], (list, tuple)):
        runs = tuple(runs[0])
    if not runs:
        raise ValueError("diagnose needs at least one measured run")
    # records of one unit may differ in rate: each is simulated at its own sample time (the mechanics
    # discretised exactly per record, analysis/model.py), the parameters shared; fs is the fastest
    fs = max(1.0 / r.T for r in runs)
    # 1. the problem: first look, model choice, start-up transient, segments (long records: a subset)
    pb, settles, long = _problem(runs, fs, fine)
    # 2. the nominal fit (and the mechanics tried on a record whose first look shows no resonance)
    nominal = fit_nominal(pb)
    model_reason = pb.model_reason
    if progress:
        progress(1, 3, "nominal fit")
    if pb.quasi_static and not pb.look.mechanics_identifiable:
        dyn, why = try_mechanics(pb, nominal)
        timing = lambda f: fit_antialias(pb, fit_delay(pb, f)[0])[0]  # noqa: E731
        if dyn is None:   # the mechanics may show only through the DAC's timing and x's anti-aliasing low-pass
            dyn, why2 = try_mechanics(pb, nominal, refine=timing)
            why = why if dyn is None else why2
        paths = [e for e in fit_candidates() if e.reopens_mechanics]
        if dyn is None and paths:
            # a slow drive path the dynamic fit lacks bends the first mode into its lag (f1 undetermined):
            # the mechanics judged as the selection would fit them, with that path
            dyn, why3 = try_mechanics(pb, nominal, refine=timing, judge=lambda f: min(
                (fit_effect(pb, f, e) for e in paths), key=pb.sse_ident))
            why = f"{why}; {why3}" if dyn is None else why3
        if dyn is not None:
            nominal, model_reason = dyn, why
        else:
            model_reason = f"{model_reason}; {why}"
    nominal, delay_reason = fit_delay(pb, nominal)      # the record's u->x timing (not an effect)
    nominal, aa_reason = fit_antialias(pb, nominal, long)   # x's anti-aliasing low-pass (neither)
    nominal, image_reason = fit_image(pb, nominal, fit_delay)   # or a first mode above 0.45 fs
    nominal, free_reason = fit_free_start(pb, nominal)   # the first mode's initial state (neither)
    if pb.free:       # the timing was fitted on a residual the start's ringing dominated
        nominal, why = refit_delay(pb, nominal)
        free_reason = "; ".join(r for r in (free_reason, why) if r)
    nominal, rate_reason = restart_rate(pb, nominal)     # the hysteresis rate from its scale, at that timing
    model_reason = "; ".join(r for r in (model_reason, delay_reason, aa_reason, image_reason, free_reason,
                                         rate_reason) if r)
    r_before = nominal.model - pb.x
    noise, noise_method, noise_detail = _noise(pb, r_before, fs)
    # 3. the static probe, fitted and scored on the fit's samples (its columns come from the nominal
    # model there): compared with the first round's gains on the same samples, before any rescoring
    probe = fit_effect(pb, nominal, STATIC)
    whole: dict = {}
    rescore = None
    if long:   # every candidate's validation on all samples; its fit on the subset stays for the tests
        pb._cache.clear()      # (recomputed where needed): memory for the chunks
        whole[NOMINAL] = lg.whole_record(pb, nominal, keep=True)
        lg._rescore(pb, nominal, whole[NOMINAL][0])

        def rescore(f: Fit) -> None:
            lg._rescore(pb, f, lg.whole_record(pb, f)[0])
    # 4. forward selection
    def floor_of(f: Fit) -> float:
        pb.use(f)       # its own nuisances (the low-pass behind which first differences are read)
        return _noise(pb, f.model - pb.x, fs)[0]

    sel = select(pb, nominal, noise, candidates=fit_candidates(), rescore=rescore, floor_of=floor_of)
    if sel.floor is not None and sel.floor.of:
        noise = sel.floor.sigma
        noise_detail = (f"{noise_detail}; the floor is the lowest of the significant first-round fits' residuals, "
                        f"{sel.floor.of}'s: {noise * NM:.4g} nm against the nominal residual's "
                        f"{sel.floor.nominal * NM:.4g} nm")
    if progress:
        progress(2, 3, "candidate effects")
    first = sel.first_round
    adm1 = [f for f in (first.fits if first else []) if f.effect not in first.rejected]
    best_fit_gain = max((nominal.bic_fit - f.bic_fit for f in adm1), default=None)
    static = decision.static_wins(decision.Score(NOMINAL, nominal.rss_fit, nominal.n_fit, 0),
                                  decision.Score(STATIC.name, probe.rss_fit, probe.n_fit, probe.k_added),
                                  noise, best_fit_gain, named=bool(sel.chosen))
    # 5. the verdict
    amb = sel.ambiguous if not sel.chosen else None
    verdict = decision.verdict(sel.chosen, nominal.rms_val, noise, static=static, ambiguous=amb is not None)
    chosen = sel.final
    reason = _reason(pb, sel, verdict, nominal, probe, noise, static, best_fit_gain)
    effect = sel.chosen[0] if sel.chosen else verdict
    # 6. what the stage is, what is identified, per record
    rv_before = r_before[pb.valid]
    rv_after = (chosen.model - pb.x)[pb.valid]
    hyst = _hysteresis(pb, runs, chosen, fine)
    rel_se, at_bound, not_id, flags = _identification(pb, nominal, model_reason)
    if long and chosen is not nominal:
        whole["chosen"] = lg.whole_record(pb, chosen, keep=True)
    records = _records(pb, runs, r_before, chosen, whole, long)
    description = {}
    if verdict == "unexplained":
        description = _describe(pb, r_before, fs, probe, nominal, static)
    segments = {"identification_samples": int(pb.ident.sum()), "validation_samples": int(pb.valid.sum()),
                "block_samples": pb.blocks, "phase_mismatch": pb.phase_mismatch,
                "settle_samples": pb.settle, "settle": [w for _, w in settles]}
    cands = first.fits if first else []
    rejected = dict(first.rejected) if first else {}
    fits = {"nominal": nominal, "chosen": chosen, "problem": pb, "candidates": cands, "selection": sel}
    if long:
        _long_outputs(pb, runs, whole, chosen is not nominal, segments, fits, fs)
    if progress:
        progress(3, 3, "validation")
    gains = first.step.gains if first else {}
    return Diagnosis(
        files=[str(r.path) for r in runs], effect=effect, reason=reason,
        model=QUASI_STATIC if pb.quasi_static else DYNAMIC, model_reason=model_reason,
        residual_rms_before=nominal.rms_val, residual_rms_after=chosen.rms_val, noise_rms=noise,
        noise_method=noise_method, noise_detail=noise_detail, residual_description=description,
        whiteness_before=rs.whiteness(rv_before), whiteness_after=rs.whiteness(rv_after),
        cross_correlation_before=rs.cross_correlations(r_before, pb.run.u, pb.run.t, pb.T),
        nominal=stage_model(pb, nominal),
        augmented=AugmentedModel(stage=stage_model(pb, chosen),
                                 effect=chosen.spec[0].result(pb, chosen) if chosen.spec else None,
                                 effects=[e.result(pb, chosen) for e in chosen.spec]),
        candidates=[Candidate(effect=c.effect, residual_rms=c.rms_val, bic_gain=gains.get(c.effect, math.nan),
                              params={k: v for k, v in c.params.items() if k not in ("a", "a0bar", "a1")},
                              rejected=rejected.get(c.effect, "")) for c in cands],
        rejected=rejected, at_bound=at_bound, not_identified=not_id, relative_std_error=rel_se,
        first_look={"method": pb.look.method, "static_gain": pb.look.static_gain, "resonance_hz": pb.look.resonance_hz,
                    "zeta": pb.look.zeta, "peaks_hz": pb.look.peaks_hz, "band_hz": list(pb.look.band_hz),
                    "drive_periods_s": pb.look.drive_periods_s, "reason": pb.look.reason},
        hysteresis=hyst, samples=len(pb.x) if not long else sum(len(r.u) for r in runs), sample_rate_hz=fs,
        segments=segments, records=records, warnings=list(pb.run.warnings), fits=fits,
        verdict=verdict, effects=_chosen_effects(pb, sel, noise), selection=[r.as_dict() for r in sel.history],
        flags=flags,
    )


# ----------------------------------------------------------------------------- stages

def _problem(runs, fs: float, fine: int) -> tuple[Problem, list, bool]:
    """The Problem of the records: first look, model choice, start-up transient, long-record subsets."""
    subsets = [lg.long_subset(r, 1.0 / r.T) if len(r.u) > lg.LONG_SAMPLES else None for r in runs]
    long = any(sub is not None for sub in subsets)
    if not long:
        u_all = np.concatenate([r.u for r in runs])
        x_all = np.concatenate([r.x for r in runs])
        look = first_look(u_all, x_all, fs) if len(runs) == 1 else _joint_look(runs)
        del u_all, x_all
    else:
        look = _joint_look([p for r, sub in zip(runs, subsets) for p in (lg._segment_runs(sub) if sub else [r])])
        for r, sub in zip(runs, subsets):
            if sub is not None:
                sub.block = lg._long_block(r, look.drive_periods_s)
    qs, model_reason = _model_choice(look, fs)
    settles = [settle_samples(r.x, 1.0 / r.T, look.band_hz[1]) for r in runs]
    # a long record: the start-up transient within the first segment (the subset starts at the record's start)
    settle = [min(s, int(sub.stops[0] - sub.starts[0])) if sub else s for (s, _), sub in zip(settles, subsets)]
    pb = Problem([sub.run() if sub else r for r, sub in zip(runs, subsets)], fine=fine, look=look, quasi_static=qs,
                 settle=settle, subsets=subsets, cache_bytes=CACHE_BYTES if long else math.inf)
    pb.model_reason = model_reason
    return pb, settles, long


MIN_NOISE_SAMPLES = 64    # a record shorter than this after its start-up transient: the floor from all of it


def _noise(pb: Problem, r_before: np.ndarray, fs: float) -> tuple[float, str, str]:
    """Noise floor per record (at its own rate) from the nominal residual after the start-up transient,
    by the estimator the excitation cannot inflate (analysis/noise.py); RMS over records weighted by
    their samples (a long record: over its segments, each after its warm-up)."""
    parts = []
    for r, sl, sub, s in zip(pb.runs, pb.slices, pb.subsets, pb.settle):
        if sub is None:
            # from the end of the start-up transient, as the residual is judged: before it the model's
            # start differs from the stage's by orders of magnitude more than the noise (issue 22: a
            # 57.6 nm floor from the band over the whole record, 1.29 nm after it, residual 2.1 nm)
            s = int(s) if len(r.u) - int(s) >= MIN_NOISE_SAMPLES else 0
            parts.append((r.path, r.x[s:], r.u[s:], r_before[sl][s:], 1.0 / r.T))
            continue
        rb, o = r_before[sl], 0
        for a, b, w in zip(sub.starts, sub.stops, sub.warmup):
            o0, o = o + int(w), o + int(b - a)
            parts.append((f"{r.path} [{int(a + w)}:{int(b)}]", r.x[o0:o], r.u[o0:o], rb[o0:o], 1.0 / r.T))
    ests = [noise_floor(x_, u_, fs_, residual=rb_) for _, x_, u_, rb_, fs_ in parts]
    # first differences of noise behind the fitted anti-aliasing low-pass: its correlation (antialias.py)
    ests = [_behind(e, rb_, pb) if e.method == "first_difference" else e for e, (_, _, _, rb_, _) in zip(ests, parts)]
    # pooled as the residual's RMS is, over samples: records of other lengths or rates weigh by their
    # samples (equal parts: the plain RMS over them)
    w = np.array([len(x_) for _, x_, *_ in parts], dtype=float)
    noise = float(np.sqrt(np.sum(w * [e.sigma ** 2 for e in ests]) / np.sum(w)))
    methods = sorted({e.method for e in ests})
    method = methods[0] if len(methods) == 1 else "+".join(methods)
    detail = ests[0].detail if len(ests) == 1 else "; ".join(
        f"{p}: {e.method}, {e.sigma * NM:.4g} nm: {e.detail}" for (p, *_), e in zip(parts, ests))
    return noise, method, detail


def _behind(e, rb: np.ndarray, pb: Problem):
    got = first_difference_sigma(rb, pb.aa, pb.fine)
    return e if got is None else dataclasses.replace(e, sigma=got[0], detail=f"{e.detail}; {got[1]}")


def _leftover(pb: Problem, sel: Selection, noise: float) -> tuple[float, str] | None:
    """(the noise floor and what the chosen effects leave by construction together [m], what that is)
    (EffectFit.leftover), or None when they leave nothing."""
    parts = [e.leftover(e.result(pb, sel.final)) for e in sel.final.spec]
    parts = [(rms, what) for rms, what in parts if rms > 0]
    if not parts:
        return None
    expect = float(np.sqrt(noise ** 2 + sum(rms ** 2 for rms, _ in parts)))
    return expect, "; ".join(f"{what} {rms * NM:.3g} nm" for rms, what in parts)


def _reason(pb: Problem, sel: Selection, verdict: str, nominal: Fit, probe: Fit, noise: float, static: bool,
            best_fit_gain: float | None) -> str:
    before = nominal.rms_val
    if static:
        probe_gain = nominal.bic_fit - probe.bic_fit
        best_txt = f"; the best admissible effect gains {best_fit_gain:.1f}" if best_fit_gain is not None else ""
        share = decision.excess_share(before, probe.rms_val, noise)
        return (f"residual {before * NM:.3g} nm against a noise floor of {noise * NM:.3g} nm is a static function of "
                f"the displacement: x^2 and x^3 terms of the model lower it to {probe.rms_val * NM:.3g} nm (BIC gain "
                f"{probe_gain:.1f}, {100 * share:.0f} % of the excess){best_txt}: a sensor or actuator nonlinearity, "
                "which no effect of the library explains")
    steps = [r.step.reason for r in sel.rounds if r.step.chosen]
    last = sel.rounds[-1].step if sel.rounds else None
    if sel.chosen:
        final = sel.final.rms_val
        why = last.reason if last and not last.chosen else f"at most {decision.MAX_EFFECTS} effects"
        left = _leftover(pb, sel, noise) if final > decision.NOISE_FACTOR_OK * noise else None
        head = f"; final residual {final * NM:.3g} nm"
        if final <= decision.NOISE_FACTOR_OK * noise:
            tail = f"{head}, within {decision.NOISE_FACTOR_OK:g} x the noise floor"
        elif left and final <= decision.NOISE_FACTOR_OK * left[0]:
            tail = (f"{head} is {final / noise:.2f} x the noise floor {noise * NM:.3g} nm, within "
                    f"{decision.NOISE_FACTOR_OK:g} x the noise and what the model cannot follow by construction "
                    f"together ({left[0] * NM:.3g} nm; {left[1]}): nothing else is needed to explain it")
        else:
            tail = (f"{head} is {final / noise:.2f} x the noise floor {noise * NM:.3g} nm: part of it stays "
                    f"unexplained ({why})" + (f"; the model cannot follow by construction {left[1]}" if left else ""))
        return "; then ".join(steps) + tail
    if verdict == "none":
        return (f"nominal residual {before * NM:.3g} nm is within {decision.NOISE_FACTOR_NONE} x the noise floor "
                f"{noise * NM:.3g} nm and no admissible effect improves it significantly")
    return (f"residual {before * NM:.3g} nm against a noise floor of {noise * NM:.3g} nm; "
            f"{last.reason if last else 'no candidate'}: no effect of the library explains it")


def _chosen_effects(pb: Problem, sel: Selection, noise: float) -> list[ChosenEffect]:
    out = []
    for parent, f, rnd in zip(sel.path[:-1], sel.path[1:], [r for r in sel.rounds if r.step.chosen]):
        eff = f.spec[-1]
        out.append(ChosenEffect(effect=eff.name, params=eff.result(pb, sel.final),
                                residual_rms_before=parent.rms_val, residual_rms_after=f.rms_val,
                                bic_gain=rnd.step.gains[eff.name], excess_share=rnd.step.shares[eff.name]))
    return out


def _hysteresis(pb: Problem, runs, chosen: Fit, fine: int) -> dict:
    cur_run = runs[0]
    sub0 = pb.subsets[0]
    if sub0 is not None:   # the first segment: contiguous from the record's start
        m = int(sub0.stops[0])
        cur_run = MeasuredRun(runs[0].path, runs[0].t[:m], runs[0].u[:m], runs[0].x[:m],
                              None if runs[0].i is None else runs[0].i[:m], sample_time=runs[0].T)
    cur = current_fit(cur_run, chosen.params["a"], fine, pb.shift, pb.hold)
    hyst = {"identified_from": "current and displacement" if cur else "displacement alone (no current column)"}
    if cur:
        hyst.update(cur)
        hyst["b0bar"] = chosen.coef["b0bar*c"] / cur["c"] if cur["c"] else float("nan")
        if pb.quasi_static:
            hyst["b0bar_over_a0bar"] = hyst.pop("b0bar")
    return hyst


LAG_MAX_ZETA = 1.0   # a flexure's first mode is at most critically damped: its lag 2 zeta / w1 <= 1 / (pi f1)


def _identification(pb: Problem, nominal: Fit, model_reason: str):
    """(relative standard errors, parameters at a bound, not identified with why, flags)."""
    se = pb.std_errors(nominal, marginal=True)
    at_bound = pb.at_bounds(nominal)
    rel_se = {k: se.get(k, math.inf) for k in pb.nl_names()}
    # the static gains are b0bar c / a0bar, b0bar b / a0bar with a0bar = (2 pi f1)^2
    f_err = 2 * se.get("resonance_hz", 0.0) if not pb.quasi_static else 0.0
    rel_se["gain_c"] = math.hypot(se.get("b0bar*c", math.inf), f_err)
    rel_se["gain_b"] = math.hypot(se.get("b0bar*b", math.inf), f_err)
    if not pb.quasi_static:   # lag = 2 zeta / w1 (the errors' correlation ignored: an upper bound)
        rel_se["lag"] = math.hypot(se.get("zeta", math.inf), se.get("resonance_hz", math.inf))
    not_id = _not_identified(pb, rel_se, at_bound, model_reason)
    flags = []
    if pb.quasi_static and pb.look is not None:
        # the first mode's lag 2 zeta / w1 needs f1 <= LAG_MAX_ZETA / (pi lag); a mode that low would sit
        # inside the band the drive excites, where the first look found none: not the mode's lag
        lag = nominal.params["lag"]
        f_need = LAG_MAX_ZETA / (math.pi * lag)
        band_top = float(pb.look.band_hz[1])
        if math.isfinite(band_top) and f_need < band_top:
            why = (f"lag {lag:.3g} s would need a first mode at or below {f_need:.3g} Hz (damping <= "
                   f"{LAG_MAX_ZETA:g}), inside the band the drive excites (up to {band_top:.3g} Hz) where the record "
                   "shows none: outside physics for the first mode (a slower effect bent into it), not identified")
            not_id["lag"] = why
            flags.append(why)
    return rel_se, at_bound, not_id, flags


def _records(pb: Problem, runs, r_before, chosen: Fit, whole: dict, long: bool) -> list[RecordResidual]:
    records = []
    if long:
        after = whole.get("chosen", whole[NOMINAL])
        for r, (b0, n0), (b1, _) in zip(runs, whole[NOMINAL][0], after[0]):
            records.append(RecordResidual(file=str(r.path), samples=len(r.u), sample_rate_hz=1.0 / r.T,
                                          residual_rms_before=math.sqrt(b0 / n0), residual_rms_after=math.sqrt(b1 / n0)))
        return records
    for r, sl in zip(runs, pb.slices):
        v = pb.valid[sl]
        records.append(RecordResidual(
            file=str(r.path), samples=len(r.t), sample_rate_hz=1.0 / r.T,
            residual_rms_before=float(np.sqrt(np.mean(r_before[sl][v] ** 2))),
            residual_rms_after=float(np.sqrt(np.mean((chosen.model - pb.x)[sl][v] ** 2)))))
    return records


def _describe(pb: Problem, r_before, fs: float, probe: Fit, nominal: Fit, static: bool) -> dict:
    """Where the residual lives (residual.describe_residual), per record for its periodicity."""
    used = pb.ident | pb.valid          # the start-up transient left out
    # the spectra need one rate: of records at another rate than the fastest, none is described
    for r, sl in zip(pb.runs, pb.slices):
        if abs(1.0 / r.T - fs) > 1e-6 * fs:
            used[sl] = False
    bounds = [(int(used[:sl.start].sum()), int(used[:sl.stop].sum())) for sl in pb.slices]
    other = min((len(getattr(getattr(r, "drives", None), "names", ()) or ()) for r in pb.runs), default=0)
    description = rs.describe_residual(r_before[used], pb.run.u[used], pb.run.t[used], fs, x=pb.x[used],
                                       records=bounds, other_drives=other)
    probe_gain = nominal.bic_fit - probe.bic_fit
    description["static_function_of_x"] = {
        "bic_gain": probe_gain, "residual_rms": probe.rms_val,
        "coefficients_m": {"P2": probe.coef["static_P2"], "P3": probe.coef["static_P3"]},
        "explains_best": bool(static)}
    if static:
        description["summary"] += (f"; a static function of x (P2, P3 of the model's displacement) lowers it "
                                   f"to {probe.rms_val * NM:.3g} nm (BIC gain {probe_gain:.1f}), more than any "
                                   "effect of the library: a static nonlinearity of the sensor or actuator")
    return description


def _long_outputs(pb: Problem, runs, whole: dict, augmented: bool, segments: dict, fits: dict, fs: float) -> None:
    n_all, n_val = sum(len(r.u) for r in runs), sum(n for _, n in whole[NOMINAL][0])
    segments.update(identification_samples=n_all - n_val, validation_samples=n_val, fit_subset={
        "rule": (f"records over {lg.LONG_SAMPLES} samples are fitted on {lg.SEGMENTS} segments of "
                 f"{lg.FIT_SAMPLES // lg.SEGMENTS} samples spread from start to end (warm-up "
                 f"{max(int(max(sb.warmup)) for sb in pb.subsets if sb) / fs:.3g} s at each later "
                 "segment's start, in neither set; creep over the whole record); every candidate "
                 f"is scored on all samples, in chunks of {lg.EVAL_CHUNK} (states carried from chunk to chunk)"),
        "identification_samples": int(pb.ident.sum()), "validation_samples": int(pb.valid.sum()),
        "segments": [[[int(a), int(b), int(w)] for a, b, w in zip(sub.starts, sub.stops, sub.warmup)]
                     if sub else None for sub in pb.subsets]})
    # the plots and the recording show the whole record(s)
    whole_run = runs[0] if len(runs) == 1 else _concat_runs(list(runs))
    valid = np.concatenate([np.resize(np.r_[np.zeros(L, bool), np.ones(L, bool)], len(r.u)) if sub else pb.valid[sl]
                            for r, sub, L, sl in zip(runs, pb.subsets, pb.blocks, pb.slices)])
    cat = lambda ms: ms[0] if len(ms) == 1 else np.concatenate(ms)  # noqa: E731
    fits.update(record=whole_run, valid=valid, model_before=cat(whole[NOMINAL][1]),
                model_after=cat(whole["chosen" if augmented else NOMINAL][1]))
    pb._cache.clear()     # the subset's design (up to CACHE_BYTES) is not needed any more


def _joint_look(runs) -> FirstLook:
    """First look of several records (each at its own rate): each record's, the one with the clearest
    resonance first (the drive periods of all of them)."""
    looks = [first_look(r.u, r.x, 1.0 / r.T) for r in runs]
    ok = [lk for lk in looks if lk.mechanics_identifiable]
    base = min(ok, key=lambda lk: lk.zeta) if ok else looks[0]
    periods = sorted({p for lk in looks for p in lk.drive_periods_s})
    return FirstLook(base.static_gain, base.resonance_hz, base.zeta, base.method, base.peaks_hz, base.band_hz,
                     periods, base.mechanics_identifiable, base.reason, base.notes)


def write_json(path: Path, result) -> None:
    """diagnosis.json (strict JSON) of a Diagnosis, or of the report dict that carries one."""
    import json

    from ...io.tables import atomic_write

    d = result.get("_diagnosis") if isinstance(result, dict) else result
    if isinstance(d, Diagnosis):
        atomic_write(path, d.to_json())
        return
    clean = {k: v for k, v in result.items() if not k.startswith("_")}
    atomic_write(path, json.dumps(clean, indent=2, allow_nan=False) + "\n")
