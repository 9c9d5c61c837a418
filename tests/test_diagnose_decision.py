"""The decision of the diagnosis as a pure function (analysis/diagnose/decision.py): plain numbers in,
verdict out; and the forward selection's nesting (a candidate starts from its parent's optimum)."""

import math

import numpy as np
import pytest

from piezorun.analysis.diagnose import decision as dc
from piezorun.analysis.diagnose.decision import Score

N = 100_000
NOISE = 1e-9       # [m]


def _s(name, rms, k=0, **kw):
    return Score(name, rms * rms * N, N, k, **kw)


def test_bic_is_n_log_rss_plus_k_log_n():
    """Schwarz (1978): N ln(RSS/N) + k ln N, by hand for N = 100, RSS = 2, k = 3."""
    assert dc.bic(2.0, 100, 3) == pytest.approx(100 * math.log(0.02) + 3 * math.log(100), rel=1e-12)


def test_the_parameter_penalty_decides_a_small_cut():
    """A 12-parameter bank that lowers the RSS by 0.1 % over 1e5 samples: N ln(1/0.999) = 100.05 of
    fit against 12 ln(1e5) = 138.2 of penalty: a gain of -38, not added. Without k ln N the gain
    would be +100 and the bank would be named (the mutation issue 21 says survived)."""
    parent = _s("nominal", 3e-9)
    bank = Score("creep", parent.rss * 0.999, N, 12, flexible=True)
    assert dc.gain(parent, bank) == pytest.approx(N * math.log(1 / 0.999) - 12 * math.log(N), rel=1e-9)
    assert dc.gain(parent, bank) < 0
    # the same cut with a big enough share of the excess: only the penalty stops it
    step = dc.choose(parent, [bank], NOISE, min_share=0.0)
    assert step.chosen is None
    # one parameter: 100.05 - 11.5 = 88.5 >= 25: added
    one = Score("drift", parent.rss * 0.999, N, 1)
    assert dc.choose(parent, [one], NOISE, min_share=0.0).chosen == "drift"


def test_excess_share_of_the_parent_over_the_noise_floor():
    # 2.39 -> 1.40 nm over a 0.81 nm floor (issue 22's slow amplifier): 74 % of the excess, named
    assert dc.excess_share(2.39, 1.40, 0.81) == pytest.approx((2.39**2 - 1.40**2) / (2.39**2 - 0.81**2))
    assert dc.excess_share(2.39, 1.40, 0.81) > dc.MIN_EXCESS_SHARE
    assert dc.excess_share(1.0, 0.9, 1.2) == 0.0      # no excess: nothing to remove


def test_a_significant_cut_at_the_floor_names_nothing():
    """Issue 22's clean 300 s record: 1.111 nm against 1.108 nm; a probe gaining 40 BIC over 3 M
    samples is a change in the fifth digit. Within 1.15x the floor: nothing added, verdict none."""
    n = 3_000_000
    parent = Score("nominal", (1.111e-9) ** 2 * n, n, 0)
    cand = Score("creep", parent.rss * math.exp(-(40 + 12 * math.log(n)) / n), n, 12, flexible=True)
    assert dc.gain(parent, cand) == pytest.approx(40.0, abs=1e-3)
    step = dc.choose(parent, [cand], 1.108e-9)
    assert step.chosen is None and "within 1.15" in step.reason
    assert dc.verdict([], parent.rms, 1.108e-9) == "none"
    # above the floor but a 0.5 % cut of the excess: significant, still not named
    parent = _s("nominal", 2e-9)
    small = _s("creep", math.sqrt(4e-18 - 0.005 * 3e-18), k=1)
    assert dc.gain(parent, small) > dc.BIC_MIN_GAIN
    assert dc.choose(parent, [small], NOISE).chosen is None
    assert dc.verdict([], parent.rms, NOISE) == "unexplained"


def test_largest_gain_is_added_and_rejected_ones_never():
    parent = _s("nominal", 4e-9)
    a, b = _s("drift", 2e-9, k=5), _s("second_resonance", 1.2e-9, k=4)
    bad = _s("actuator_dynamics", 1.0e-9, k=2, rejected="parameter at a bound")
    step = dc.choose(parent, [a, b, bad], NOISE)
    assert step.chosen == "second_resonance"
    assert step.gains["actuator_dynamics"] > step.gains["second_resonance"]   # the best score, but refused


def test_flexible_bank_yields_to_a_specific_effect_within_the_margin():
    parent = _s("nominal", 4e-9)
    bank = Score("creep", (1.2e-9) ** 2 * N, N, 12, flexible=True)
    # the specific effect fits a bit worse: within BIC_MIN_GAIN of the bank's gain
    g_bank = dc.gain(parent, bank)
    spec_rss = parent.rss * math.exp(-(g_bank - 10 + 5 * math.log(N)) / N)
    drift = Score("drift", spec_rss, N, 5)
    assert 0 < g_bank - dc.gain(parent, drift) < dc.BIC_MIN_GAIN
    assert dc.choose(parent, [bank, drift], NOISE).chosen == "drift"
    # two specific ones that close: the record cannot tell them apart
    mode = Score("second_resonance", spec_rss, N, 5)
    step = dc.choose(parent, [mode, drift], NOISE)
    assert step.chosen is None and step.ambiguous is not None
    assert dc.verdict([], parent.rms, NOISE, ambiguous=True) == "unexplained"
    # far better than the specific one: the bank is named
    far = Score("drift", (2.5e-9) ** 2 * N, N, 5)
    assert dc.choose(parent, [bank, far], NOISE).chosen == "creep"


def _at_gain(parent, g, k, name, **kw):
    """A score whose validation BIC gain over ``parent`` is ``g`` with k parameters."""
    return Score(name, parent.rss * math.exp(-(g + k * math.log(N)) / N), N, k, **kw)


def test_swap_rule_prefers_a_specific_effect_within_the_banks_own_penalty():
    """Issue 22's blind set: a rate term of another form leaves a remainder the 12-element bank fits
    a little better. Within the bank's own penalty 12 ln N (138 at N = 1e5) of it, the specific effect
    is added; further below, the bank."""
    parent = _s("nominal", 4e-9)
    bank = Score("creep", (1.2e-9) ** 2 * N, N, 12, flexible=True)
    g = dc.gain(parent, bank)
    assert dc.swap_margin(bank) == pytest.approx(12 * math.log(N))
    rate = _at_gain(parent, g - 100.0, 2, "rate_dependent_hysteresis")      # beyond BIC_MIN_GAIN, within 138
    assert dc.meets(parent, rate, NOISE)
    assert dc.choose(parent, [bank, rate], NOISE).chosen == "rate_dependent_hysteresis"
    far = _at_gain(parent, g - 150.0, 2, "rate_dependent_hysteresis")
    assert dc.choose(parent, [bank, far], NOISE).chosen == "creep"
    # two specific ones within the margin and within BIC_MIN_GAIN of each other: cannot be told apart
    mode = _at_gain(parent, g - 110.0, 4, "second_resonance")
    step = dc.choose(parent, [bank, rate, mode], NOISE)
    assert step.chosen is None and set(step.ambiguous) == {"rate_dependent_hysteresis", "second_resonance"}


def test_backward_pass_drops_a_bank_that_only_repeats_the_specific_effects():
    """After drift was added, the bank must remove >= 30 % of the excess left: 20 % drops it."""
    noise = NOISE
    without = _s("drift", 2e-9)
    excess = without.rms ** 2 - noise ** 2
    weak = Score("creep", (without.rms ** 2 - 0.2 * excess) * N, N, 12, flexible=True)
    strong = Score("creep", (without.rms ** 2 - 0.6 * excess) * N, N, 12, flexible=True)
    assert dc.gain(without, weak) > dc.BIC_MIN_GAIN          # significant, but a small share
    assert not dc.keeps_flexible(without, weak, noise)
    assert dc.keeps_flexible(without, strong, noise)


def test_static_probe_needs_most_of_the_excess_and_never_overrides_a_named_effect():
    nominal = _s("nominal", 225.8e-9)
    noise = 51.4e-9
    # issue 22's stack: the probe removes 16 % of the excess (BIC gain thousands): not the answer
    probe = _s("static", math.sqrt(225.8e-9 ** 2 - 0.16 * (225.8e-9 ** 2 - noise ** 2)), k=2)
    assert dc.gain(nominal, probe) > 1000
    assert not dc.static_wins(nominal, probe, noise, best_effect_gain=None, named=False)
    # most of the excess and more than every effect: the answer, unless an effect was named
    probe = _s("static", 60e-9, k=2)
    g = dc.gain(nominal, probe)
    assert dc.static_wins(nominal, probe, noise, best_effect_gain=g - 1, named=False)
    assert not dc.static_wins(nominal, probe, noise, best_effect_gain=g + 1, named=False)
    assert not dc.static_wins(nominal, probe, noise, best_effect_gain=None, named=True)
    assert dc.verdict(["creep"], nominal.rms, noise) == "creep"
    assert dc.verdict(["creep", "drift"], nominal.rms, noise) == "creep + drift"
    assert dc.verdict([], nominal.rms, noise, static=True) == "unexplained"


# ---------------------------------------------------------------- the selection's nesting, on a record

@pytest.fixture(scope="module")
def compound(tmp_path_factory):
    """The README's measured run (creep), shortened, plus a 1 nm 50 Hz pickup added to x: two effects."""
    from piezorun.analysis.diagnose import diagnose
    from piezorun.analysis.measured import read_run, write_csv
    from piezorun.experiments.simulate import random_effect, simulate_run, with_effect

    from .test_diagnose import short_config

    # a quarter of the shipped run's segments (3.5 s; was halved): both effects still named (half the time)
    cfg = with_effect(short_config(0.25), random_effect("creep", np.random.default_rng(11)), 11)
    cols, _ = simulate_run(cfg)
    t = cols["t"]
    cols = dict(cols, x=cols["x"] + 1.5e-9 * np.sin(2 * np.pi * 50.3 * t + 0.4))
    path = tmp_path_factory.mktemp("compound") / "run.csv"
    write_csv(path, cols)
    return diagnose(read_run(path))


def test_every_candidate_starts_from_its_parent_and_never_fits_worse(compound):
    """Each round's candidates are the parent plus one effect, fitted from the parent's optimum: on
    the identification blocks none ends above its parent (the issue's rate-dependent and drift
    candidates scored 26 % and 21 % worse than the nominal model they extend)."""
    sel = compound.fits["selection"]
    pb = compound.fits["problem"]
    checked = 0
    for rnd in sel.rounds:
        parent_sse = pb.sse_ident(rnd.parent)
        for f in rnd.fits:
            assert f.spec[:-1] == rnd.parent.spec
            assert pb.sse_ident(f) <= parent_sse * (1 + 1e-6), (f.effect, pb.sse_ident(f) / parent_sse)
            # and on the validation blocks no worse than 1 %
            assert f.rms_val <= 1.01 * rnd.parent.rms_val, (f.effect, f.rms_val / rnd.parent.rms_val)
            checked += 1
    assert checked >= 8


def test_two_effects_are_named_in_order(compound):
    d = compound
    assert [e.effect for e in d.effects] == ["creep", "periodic_disturbance"], d.reason
    assert d.verdict == "creep + periodic_disturbance" and d.effect == "creep"
    assert d.effects[0].residual_rms_after == pytest.approx(d.effects[1].residual_rms_before)
    assert d.residual_rms_after <= dc.NOISE_FACTOR_OK * d.noise_rms
    pick = d.effects[1].params
    assert pick.pickup_hz == pytest.approx(50.3, abs=0.05) and pick.amplitudes[0] == pytest.approx(1.5e-9, rel=0.1)
    j = d.to_dict()
    assert [e["effect"] for e in j["effects"]] == ["creep", "periodic_disturbance"]
    assert j["augmented"]["effect"] == "creep" and len(j["augmented"]["effects"]) == 2
    back = type(d).from_json(d.to_json())
    assert [e.effect for e in back.effects] == ["creep", "periodic_disturbance"]
    assert back.effects[1].params == pick and back.augmented.effects[0] == d.augmented.effects[0]


def test_other_recorded_drives_are_named_cross_coupling(tmp_path):
    """A clean paper-like record plus a second drive u_2 (a 5 V RMS multisine, 1-50 Hz) coupled to x through a
    40 nm/V path on the first mode (effects/cross_coupling.truth): the selection's candidate built
    from the u_2 column is named, and it takes the residual to the noise floor."""
    from piezorun.analysis.diagnose import diagnose
    from piezorun.analysis.measured import read_run, write_csv
    from piezorun.effects import cross_coupling as cc
    from piezorun.experiments.simulate import simulate_run, with_effect

    from .test_diagnose import short_config

    cols, truth = simulate_run(with_effect(short_config(0.25), {"name": "none"}, 21))   # 3.5 s (was halved)
    T = float(cols["t"][1] - cols["t"][0])
    # u_2 within the band u excites (above it, the noise floor's band estimator would count its path as noise)
    p = cc.Params(name="cross_coupling", gains=[40e-9 / 5.0], mode_hz=math.sqrt(truth.a0bar) / (2 * math.pi),
                  zeta=truth.a1 / (2 * math.sqrt(truth.a0bar)), drive_band_hz=(1.0, 50.0))
    d, xc = cc.truth(p, n=len(cols["x"]), T=T, rng=np.random.default_rng(3))
    path = tmp_path / "xc.csv"
    write_csv(path, {"t": cols["t"], "u": cols["u"], "u_2": d[:, 0], "x": cols["x"] + xc})
    res = diagnose(read_run(path))
    assert [e.effect for e in res.effects][:1] == ["cross_coupling"], res.reason
    assert res.residual_rms_before > 3 * res.noise_rms
    assert res.residual_rms_after <= dc.NOISE_FACTOR_OK * res.noise_rms, res.reason
    gain = res.effects[0].params.paths[0].static_gain
    assert gain == pytest.approx(40e-9 / 5.0, rel=0.05)


# ---------------------------------------------------------------- the backward pass, on a table of fits

class _Eff:
    def __init__(self, name, k, flexible=False):
        self.name, self.k, self.flexible = name, k, flexible

    def admissible(self, pb):
        return None

    def __repr__(self):
        return self.name


class _Fit:
    """What the selection reads of a fit: its spec, validation RSS over N samples, parameters added."""

    def __init__(self, spec, rms):
        self.spec, self.effect = tuple(spec), (spec[-1].name if spec else "nominal")
        self.rss_val, self.n_val, self.k_added = rms * rms * N, N, sum(e.k for e in spec)
        self.rms_val, self.notes = rms, []

    @property
    def effects(self):
        return [e.name for e in self.spec]


def _table_selection(monkeypatch, table, floor_of=None):
    """select() on a fake problem whose residual [nm] for each set of effects is ``table``'s."""
    from piezorun.analysis.diagnose import selection as sl

    def fit_effect(pb, parent, eff):
        spec = parent.spec + (eff,)
        return _Fit(spec, table[frozenset(e.name for e in spec)] * 1e-9)

    monkeypatch.setattr(sl, "fit_effect", fit_effect)
    monkeypatch.setattr(sl, "degenerate", lambda *a: None)
    monkeypatch.setattr(sl, "_cancellation", lambda pb, f: (None, None, None))

    class PB:
        def tangent(self, f):
            return None

        def use(self, f):       # the fits carry no effect data here
            pass

    effs = (_Eff("creep", 12, flexible=True), _Eff("drift", 5), _Eff("rate_dependent_hysteresis", 2))
    return sl.select(PB(), _Fit((), table[frozenset()] * 1e-9), NOISE, candidates=effs, floor_of=floor_of)


def test_the_floor_is_re_estimated_on_the_significant_first_round_fits(monkeypatch):
    """Issue 22's blind set: the nominal residual at 1.075 x a band floor that the nominal model's misfit
    had raised (a mode above the excited band), a second mode gaining a BIC of 1620: the round stopped
    within 1.15 x the floor. On the candidate's residual the floor reads lower, and that is the floor:
    the effect is named. A fit that is not significant (drift, BIC gain < 25) lends no floor, however
    low its residual's estimate."""
    T = {frozenset(): 1.075, frozenset({"creep"}): 1.0749, frozenset({"drift"}): 1.075,
         frozenset({"rate_dependent_hysteresis"}): 0.95}
    for k in [("creep", "drift"), ("creep", "rate_dependent_hysteresis"), ("drift", "rate_dependent_hysteresis")]:
        T[frozenset(k)] = 0.95
    T[frozenset({"creep", "drift", "rate_dependent_hysteresis"})] = 0.95
    assert not _table_selection(monkeypatch, T).chosen       # the nominal floor: within 1.15 x it
    asked = []

    def floor_of(f):
        asked.append(f.effect)
        return {"rate_dependent_hysteresis": 0.85e-9, "drift": 0.1e-9, "creep": 0.5e-9}[f.effect]

    sel = _table_selection(monkeypatch, T, floor_of)
    assert sel.floor.of == "rate_dependent_hysteresis" and sel.floor.sigma == 0.85e-9
    assert sel.floor.nominal == NOISE
    assert sel.chosen == ["rate_dependent_hysteresis"]
    assert asked == ["rate_dependent_hysteresis"]          # creep and drift gain < 25: never asked


def test_backward_pass_gives_the_specific_effects_the_banks_place(monkeypatch):
    """Issue 22's blind set, drift + rate named creep + drift: the bank took the slow part first and the
    rate term's share after it. Run with the specific effects first, drift + rate leave almost nothing,
    and the bank on top of them removes 20 % of the excess left: it is dropped."""
    T = {frozenset(): 4.0, frozenset({"creep"}): 2.0, frozenset({"drift"}): 2.6,
         frozenset({"rate_dependent_hysteresis"}): 3.0, frozenset({"creep", "drift"}): 1.3,
         frozenset({"creep", "rate_dependent_hysteresis"}): 1.8, frozenset({"drift", "rate_dependent_hysteresis"}): 1.05,
         frozenset({"creep", "drift", "rate_dependent_hysteresis"}): 1.29}
    # (creep + drift + rate at 1.29 nm: the rate term buys nothing once the bank has its part: the forward
    # selection stops at creep + drift)
    T[frozenset({"creep", "drift", "rate_dependent_hysteresis"})] = math.sqrt(1.3 ** 2 - 0.1 * (1.3 ** 2 - 1))
    sel = _table_selection(monkeypatch, T)
    assert [r.step.chosen for r in sel.superseded][:2] == ["creep", "drift"]    # the forward pass
    assert sel.chosen == ["drift", "rate_dependent_hysteresis"] and sel.dropped == ["creep"]
    assert "backward pass: creep dropped" in sel.rounds[-1].step.reason
    assert sel.first_round is sel.superseded[0]


def test_backward_elimination_drops_a_first_pick_the_later_effects_make_redundant(monkeypatch):
    """Issue 22's stack (creep + rate-dependent hysteresis): neither alone takes 30 % of the excess, so
    drift is picked first, then creep and the rate term; refitted without it, creep + rate reach the floor
    and drift on top of them buys nothing: it is dropped (and the bank kept: without it, drift + rate stall)."""
    T = {frozenset(): 4.0, frozenset({"creep"}): 3.6, frozenset({"drift"}): 3.3,
         frozenset({"rate_dependent_hysteresis"}): 3.8, frozenset({"creep", "drift"}): 2.0,
         frozenset({"creep", "rate_dependent_hysteresis"}): 1.0, frozenset({"drift", "rate_dependent_hysteresis"}): 3.1,
         frozenset({"creep", "drift", "rate_dependent_hysteresis"}): 1.0}
    sel = _table_selection(monkeypatch, T)
    forward = [r.step.chosen for r in sel.superseded if r.step.chosen]
    assert forward == ["drift", "creep", "rate_dependent_hysteresis"]
    assert sel.chosen == ["creep", "rate_dependent_hysteresis"] and sel.dropped == ["drift"]
    assert any("backward pass: drift dropped" in r.step.reason for r in sel.rounds)
    assert sel.final.rms_val == 1e-9


def test_backward_elimination_keeps_effects_that_each_meet_the_rule_on_top_of_the_others(monkeypatch):
    """Two effects each needed on top of the other: the forward answer stands, nothing superseded."""
    T = {frozenset(): 4.0, frozenset({"creep"}): 3.0, frozenset({"drift"}): 2.5,
         frozenset({"rate_dependent_hysteresis"}): 3.9, frozenset({"creep", "drift"}): 1.0,
         frozenset({"creep", "rate_dependent_hysteresis"}): 2.9, frozenset({"drift", "rate_dependent_hysteresis"}): 2.4,
         frozenset({"creep", "drift", "rate_dependent_hysteresis"}): 1.0}
    sel = _table_selection(monkeypatch, T)
    assert sel.chosen == ["drift", "creep"] and not sel.dropped and not sel.superseded


def test_backward_pass_keeps_a_bank_that_the_specific_effects_do_not_replace(monkeypatch):
    """A creep record: drift takes a part of the slow residual, the bank on top still removes most of
    what is left: the forward answer (creep) stands."""
    T = {frozenset(): 4.0, frozenset({"creep"}): 1.02, frozenset({"drift"}): 3.0,
         frozenset({"rate_dependent_hysteresis"}): 3.9, frozenset({"creep", "drift"}): 1.01,
         frozenset({"creep", "rate_dependent_hysteresis"}): 1.01, frozenset({"drift", "rate_dependent_hysteresis"}): 2.9,
         frozenset({"creep", "drift", "rate_dependent_hysteresis"}): 1.0}
    sel = _table_selection(monkeypatch, T)
    assert sel.chosen == ["creep"] and not sel.dropped and not sel.superseded
