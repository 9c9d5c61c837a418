"""Long records (more than LONG_SAMPLES samples; shorter ones are fitted whole): the first look, the
fits, the noise floor, the degeneracy tests and the residual's description use SEGMENTS segments of
FIT_SAMPLES / SEGMENTS samples spread evenly from the record's start to its end (:func:`long_subset`).
Each later segment starts with WARMUP_S in neither set (the mechanics, a second mode and the
amplifier forget the jump there) and has its own initial hysteretic charge (exact for a fixed a);
offset, drift knots and pickup are the record's, and the creep's low-pass runs over the whole
record, so slow effects are seen over its whole length. The identification / validation blocks are
the whole record's (chosen on its first LONG_SAMPLES). Then every candidate and the nominal model
are run over ALL samples in chunks of EVAL_CHUNK with every fitted parameter held
(:func:`whole_record`: each chunk after a warm-up over the previous one's last samples, the
low-pass and hysteretic states carried over); the validation RSS, BIC and the decision come from
all samples. Time is linear in the length beyond the fixed cost of the fits; memory holds u, x and
the nominal and chosen models (float32) of the record, plus bounded work.
"""

from __future__ import annotations

import math

import numpy as np

from ..measured import MeasuredRun
from ..validation import choose_block
from .decision import bic
from .problem import Fit, Problem, Subset

LONG_SAMPLES = 400_000    # a record longer than this is fitted on a subset (shorter: whole, as always)
FIT_SAMPLES = 1 << 17     # samples of a long record the fit sees (its segments, warm-ups included)
SEGMENTS = 8              # segments spread evenly over a long record, the first at its start
WARMUP_S = 0.5            # [s] at each later segment's start, in neither set: the start transient dies out
EVAL_CHUNK = 1 << 19      # samples per chunk of the evaluation over the whole record


def long_subset(run: MeasuredRun, fs: float) -> Subset:
    """The segments a long record is fitted on: SEGMENTS of FIT_SAMPLES / SEGMENTS samples, evenly
    spread from its start to its end; all but the first begin with WARMUP_S seen by neither set.
    The block length is set later (:func:`_long_block`)."""
    n = len(run.u)
    Ls = FIT_SAMPLES // SEGMENTS
    starts = np.round(np.linspace(0, n - Ls, SEGMENTS)).astype(np.int64)
    W = min(int(round(WARMUP_S * fs)), Ls // 4)
    warm = np.r_[0, np.full(SEGMENTS - 1, W)].astype(np.int64)
    return Subset(run, starts, starts + Ls, warm, 0)


def _segment_runs(sub: Subset) -> list[MeasuredRun]:
    """Each segment's part after its warm-up as a record (views of the source)."""
    s = sub.source
    out = []
    for a, b, w in zip(sub.starts, sub.stops, sub.warmup):
        a = int(a + w)
        out.append(MeasuredRun(s.path, s.t[0] + s.T * np.arange(a, b, dtype=np.float64), s.u[a:b], s.x[a:b],
                               None if s.i is None else s.i[a:b], [], sample_time=s.T))
    return out


def _long_block(run: MeasuredRun, periods: list[float]) -> int:
    """The identification / validation block length of a long record: the rule of a whole record
    (blocks of at most 0.25 s, incommensurate with the drive), chosen on its first LONG_SAMPLES."""
    m = min(len(run.u), LONG_SAMPLES)
    t = run.t[0] + run.T * np.arange(m, dtype=np.float64)
    L_max = max(int(round(0.25 / run.T)), 50)
    return choose_block(t, periods, min_block=max(50, L_max // 8), max_block=L_max)


def _own_key(pb: Problem, name: str, rec: int) -> str:
    return name if len(pb.runs) == 1 else f"{name}#{rec}"


def whole_record(pb: Problem, f: Fit, keep: bool = False) -> tuple[list[tuple[float, int]], list[np.ndarray | None]]:
    """Validation (RSS [m^2], samples) of fit ``f`` on every sample of each record, and (``keep``)
    its model over each whole record [m] (float32: a long record's model at 1e-7 relative).

    A record fitted whole: from the fit. A subset record: the fitted model run over the whole
    record in chunks of EVAL_CHUNK samples, each after a warm-up of WARMUP_S over the previous
    chunk's last samples (scored there, not here), every fitted parameter held. The state is
    carried: the creep's low-pass continues from chunk to chunk, and the chunk's initial
    hysteretic charge is set so that its model continues the previous chunk's over the second
    half of the warm-up (the mechanics' start transient has died out there; no data are used)."""
    scores, models = [], []
    for rec, (r, sub, sl) in enumerate(zip(pb.runs, pb.subsets, pb.slices)):
        if sub is None:
            res = (f.model - pb.x)[sl][pb.valid[sl]]
            scores.append((float(np.sum(res ** 2)), len(res)))
            models.append(np.asarray(f.model[sl], dtype=np.float32) if keep else None)
            continue
        src = sub.source
        n = len(src.u)
        W = min(int(round(WARMUP_S / src.T)), EVAL_CHUNK // 4)
        out = np.empty(n, np.float32) if keep else None
        rss, nv, state = 0.0, 0, {}
        for s0 in range(0, n, EVAL_CHUNK):
            e0 = min(n, s0 + EVAL_CHUNK)
            w0 = max(0, s0 - W)
            ch = Subset(src, np.array([w0], np.int64), np.array([e0], np.int64), np.array([s0 - w0], np.int64),
                        sub.block)
            cp = Problem([ch.run()], fine=pb.fine, quasi_static=pb.quasi_static, subsets=[ch],
                         cache_bytes=pb.cache_bytes)
            cp.lowpass_state = state
            cp.shift, cp.hold = pb.shift, pb.hold       # the record's fitted u->x timing
            # each effect's data of the record (the creep bank, the drift's knots), not the chunk's own
            cp.effect_data = {e.name: e.chunk_data(pb.data(e), rec) for e in f.spec}
            X, S, names = cp.columns(f.spec, f.nl, f.extra)
            shared = set(cp.shared_names(f.spec)) | {n for e in f.spec for n in e.sparse_names(cp)}
            coef = np.zeros(len(names))
            for j, nm in enumerate(names):
                if nm in shared:
                    coef[j] = f.coef[nm]
                elif nm != "b0bar*qh0" or s0 == 0:
                    coef[j] = f.coef[_own_key(pb, nm, rec)]
            k = X.shape[1]
            model = X @ coef[:k]
            if S is not None:
                model += S @ coef[k:]
            if s0 > 0:
                # the chunk's initial hysteretic charge: its model continues the previous chunk's
                # over the second half of the warm-up (the start transient has died out there)
                hq = X[:, names.index("b0bar*qh0")]
                rows = slice((s0 - w0) // 2, s0 - w0)
                h_, d_ = hq[rows], tail[(s0 - w0) // 2:] - model[rows]
                den = float(np.dot(h_, h_))
                if den > 0:
                    model += hq * (float(np.dot(h_, d_)) / den)
            res = (model - cp.x)[cp.valid]
            rss += float(np.sum(res ** 2))
            nv += len(res)
            tail = model[len(model) - W:].copy()
            if keep:
                out[s0:e0] = model[s0 - w0:]
        scores.append((rss, nv))
        models.append(out)
    return scores, models


def _rescore(pb: Problem, f: Fit, scores: list[tuple[float, int]]) -> None:
    """Validation RSS, RMS, sample count and BIC of ``f`` over every sample of the records."""
    rss, n = sum(s for s, _ in scores), sum(m for _, m in scores)
    f.rss_val, f.n_val, f.rms_val = rss, n, math.sqrt(rss / n)
    f.bic = bic(rss, n, f.k_added)


