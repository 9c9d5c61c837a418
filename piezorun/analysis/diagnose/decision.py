"""The decision of the diagnosis as pure functions: numbers in (residual sums of squares, sample
counts, parameter counts, the noise floor), verdict out. No fit, no record.

- The score of a model is its validation BIC, N ln(RSS / N) + k ln N (:func:`bic`; k: parameters the
  model adds to the nominal one). A candidate's gain is its parent's BIC less its own.
- One round of the forward selection (:func:`choose`): nothing is added when the parent's residual is
  within NOISE_FACTOR_NONE x the noise floor. A candidate *meets the rule* when its gain is at least
  BIC_MIN_GAIN (a BIC difference of 10 is "very strong" evidence, Kass & Raftery 1995; 25 leaves a
  margin for the blocks' correlation) and it removes at least MIN_EXCESS_SHARE of the parent's
  *excess* residual power over the noise floor (a cut of a residual already at the floor names
  nothing, however many samples make it significant). The one with the largest gain is added. Two
  that meet the rule with gains within BIC_MIN_GAIN of each other cannot be told apart: a specific
  effect is preferred to a flexible one (the creep bank fits almost anything slow; the specific one
  has fewer parameters for the same fit), otherwise the round is ambiguous and the selection stops.
  Swap rule (:func:`swap_margin`): when the best is a flexible bank, a specific effect that meets the
  rule with a gain within the bank's own parameter penalty k ln N of it is added instead.
- Backward pass (:func:`keeps_flexible`): a chosen bank stays only if it meets the rule on top of the
  other chosen effects refitted without it.
- The static-function probe (:func:`static_wins`) names a static nonlinearity only when nothing was
  named, it meets the BIC margin, it removes at least STATIC_MIN_SHARE (most) of the nominal
  model's excess and it gains more than every admissible effect of the first round.
- :func:`verdict`: the chosen effects' names; ``none`` when nothing was named and the nominal
  residual is within NOISE_FACTOR_NONE x the floor; ``unexplained`` otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

BIC_MIN_GAIN = 25.0        # validation BIC gain required to add an effect
MIN_EXCESS_SHARE = 0.30    # share of the parent's excess residual power over the noise floor an effect must remove
STATIC_MIN_SHARE = 0.50    # share of the nominal excess the static probe must remove to be the answer
NOISE_FACTOR_NONE = 1.15   # residual within this factor of the noise floor: nothing left to explain
NOISE_FACTOR_OK = 1.25     # a final residual within this factor is consistent with the noise (reported)
MAX_EFFECTS = 3            # the selection adds at most this many effects


def bic(rss: float, n: int, k: int) -> float:
    """Bayesian information criterion N ln(RSS / N) + k ln N of a least-squares fit with N samples
    and k parameters (Schwarz 1978) [-]."""
    return n * math.log(max(rss, 1e-300) / n) + k * math.log(n)


@dataclass(frozen=True)
class Score:
    """A fitted model's validation numbers: RSS [m^2] over n samples, k parameters added to the
    nominal model; ``rejected``: why it is not admissible ("" if it is); ``flexible``: a bank."""

    name: str
    rss: float
    n: int
    k: int
    rejected: str = ""
    flexible: bool = False

    @property
    def rms(self) -> float:
        return math.sqrt(self.rss / self.n)

    @property
    def bic(self) -> float:
        return bic(self.rss, self.n, self.k)


def gain(parent: Score, cand: Score) -> float:
    """Validation BIC gain of ``cand`` over ``parent`` (positive: better)."""
    return parent.bic - cand.bic


def excess_share(parent_rms: float, rms: float, noise: float) -> float:
    """Share of the parent's excess residual power over the noise floor that a model of residual
    ``rms`` removes [-]: (parent^2 - rms^2) / (parent^2 - noise^2); 0 when there is no excess."""
    excess = parent_rms ** 2 - noise ** 2
    if not excess > 0:
        return 0.0
    return (parent_rms ** 2 - rms ** 2) / excess


@dataclass(frozen=True)
class Step:
    """The outcome of one round: the added candidate's name (None: stop), why, and each candidate's
    (gain, excess share) as scored."""

    chosen: str | None
    reason: str
    gains: dict
    shares: dict
    ambiguous: tuple[str, str] | None = None


def meets(parent: Score, cand: Score, noise: float, *, min_gain: float = BIC_MIN_GAIN,
          min_share: float = MIN_EXCESS_SHARE) -> bool:
    """An admissible candidate that is significant and removes its share of the excess."""
    return (not cand.rejected and gain(parent, cand) >= min_gain
            and excess_share(parent.rms, cand.rms, noise) >= min_share)


def choose(parent: Score, cands: list[Score], noise: float, *, min_gain: float = BIC_MIN_GAIN,
           min_share: float = MIN_EXCESS_SHARE) -> Step:
    """One round of the forward selection (module docstring)."""
    nm = 1e9
    gains = {c.name: gain(parent, c) for c in cands}
    shares = {c.name: excess_share(parent.rms, c.rms, noise) for c in cands}
    if parent.rms <= NOISE_FACTOR_NONE * noise:
        return Step(None, f"residual {parent.rms * nm:.3g} nm is within {NOISE_FACTOR_NONE:g} x the noise floor "
                          f"{noise * nm:.3g} nm", gains, shares)
    ok = sorted((c for c in cands if meets(parent, c, noise, min_gain=min_gain, min_share=min_share)),
                key=lambda c: -gains[c.name])
    if not ok:
        adm = [c for c in cands if not c.rejected]
        if not adm:
            return Step(None, "no candidate is admissible", gains, shares)
        b = max(adm, key=lambda c: gains[c.name])
        return Step(None, f"no admissible candidate meets the rule (BIC gain >= {min_gain:g} and >= "
                          f"{100 * min_share:.0f} % of the excess over the noise floor); the best, {b.name}, gains "
                          f"{gains[b.name]:.1f} and removes {100 * shares[b.name]:.1f} % of the excess", gains, shares)
    best = ok[0]
    if best.flexible:
        # the swap rule: a specific effect within the bank's own parameter penalty of it is preferred
        margin = swap_margin(best, min_gain)
        specific = [c for c in ok[1:] if not c.flexible and gains[best.name] - gains[c.name] < margin]
        if specific:
            best = specific[0]
    rivals = [c for c in ok if c is not best and abs(gains[best.name] - gains[c.name]) < min_gain]
    if rivals:
        if not best.flexible and all(c.flexible for c in rivals):
            pass
        else:
            other = rivals[0]
            return Step(None, f"the record cannot tell {best.name} from {other.name}: both meet the rule with validation "
                              f"BIC gains within {abs(gains[best.name] - gains[other.name]):.1f} (< {min_gain:g}) of "
                              "each other", gains, shares, ambiguous=(best.name, other.name))
    return Step(best.name, added_reason(best.name, parent.rms, best.rms, gains[best.name], shares[best.name], noise),
                gains, shares)


def added_reason(name: str, parent_rms: float, rms: float, g: float, share: float, noise: float) -> str:
    """Why ``name`` was added: residuals [m], its gain and share of the excess, the noise floor [m]."""
    nm = 1e9
    return (f"{name} lowers the validation residual from {parent_rms * nm:.3g} to {rms * nm:.3g} nm (BIC gain "
            f"{g:.1f}, {100 * share:.0f} % of the excess over the noise floor {noise * nm:.3g} nm)")


def dropped(name: str, on_top_of: str, parent: Score, with_: Score, noise: float) -> Step:
    """The backward pass's step that drops ``name``: what it gains on top of ``on_top_of`` (the rule)."""
    g, sh = gain(parent, with_), excess_share(parent.rms, with_.rms, noise)
    return Step(None, f"backward pass: {name} dropped: on top of {on_top_of} it gains {g:.1f} and removes "
                      f"{100 * sh:.1f} % of the excess left (the rule: >= {BIC_MIN_GAIN:g} and "
                      f">= {100 * MIN_EXCESS_SHARE:.0f} %)", {name: g}, {name: sh})


def swap_margin(flexible: Score, min_gain: float = BIC_MIN_GAIN) -> float:
    """How far below a flexible bank's gain a specific effect may score and still be preferred to it:
    the bank's own parameter penalty k ln N (what its extra elements buy in fit), at least min_gain."""
    return max(min_gain, flexible.k * math.log(flexible.n))


def keeps_flexible(without: Score, with_: Score, noise: float, *, min_gain: float = BIC_MIN_GAIN,
                   min_share: float = MIN_EXCESS_SHARE) -> bool:
    """The backward pass: a chosen flexible bank stays only if, added to the other chosen effects
    (``without``: them refitted without it), it still meets the rule (the gain and its share of the
    excess *left after* the specific effects)."""
    return meets(without, with_, noise, min_gain=min_gain, min_share=min_share)


def static_wins(nominal: Score, probe: Score, noise: float, best_effect_gain: float | None, named: bool, *,
                min_gain: float = BIC_MIN_GAIN, min_share: float = STATIC_MIN_SHARE) -> bool:
    """Is the residual a static function of x (module docstring)? ``best_effect_gain``: the largest
    gain of the first round's admissible effects (None: none); ``named``: the selection named one."""
    if named:
        return False
    g = gain(nominal, probe)
    return (g >= min_gain and excess_share(nominal.rms, probe.rms, noise) >= min_share
            and (best_effect_gain is None or g > best_effect_gain))


def verdict(chosen: list[str], nominal_rms: float, noise: float, *, static: bool = False,
            ambiguous: bool = False) -> str:
    """``none``, the chosen effects' names joined by " + ", or ``unexplained`` (module docstring)."""
    if static or (ambiguous and not chosen):
        return "unexplained"
    if chosen:
        return " + ".join(chosen)
    return "none" if nominal_rms <= NOISE_FACTOR_NONE * noise else "unexplained"
