"""The fit side of an effect (used by analysis/diagnose): the small protocol every effect module's
``Fit`` class follows, so that `diagnose` composes any list of them in one model without naming one.

A model is the nominal model (6) + (15) + sensor offset plus a tuple of these objects (a *spec*),
fitted jointly by the diagnosis' Problem; each changes the model in its place:

- ``drive``: the input transform (actuator side: a whole-sample delay and an amplifier bandwidth);
- ``width``: the width of the charge's hysteresis (15), b (1 + w |du/dt|);
- ``shared_columns`` / ``own_columns`` / ``sparse``: extra linear columns (shared by every record,
  one set per record, or a sparse block over all records).

Each object also says when it can be fitted (``admissible``), its searched parameters with a search
bound and a wider physical one (``bounds``: a fit that ends at a search bound is refitted once
within the physical bound before it is rejected), start values read from the data (``guess``, as
lmfit's models have), how many parameters it adds (``k_added``) and its typed ``result``.

``pb`` is the diagnosis' Problem and ``parent`` / ``f`` its Fit objects (analysis/diagnose/problem.py),
passed in: effects/ sits below analysis and imports neither.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

Problem = Any   # analysis.diagnose.problem.Problem (duck-typed here)
Fit = Any       # analysis.diagnose.problem.Fit

QUASI_STATIC_REASON = "not fitted: on a quasi-static record it cannot be told from the first mode's own low-frequency lag"


@dataclass(frozen=True)
class NLParam:
    """A searched parameter of an effect: its label and whether it is searched in log."""

    label: str
    log: bool = True


@dataclass(frozen=True)
class Bounds:
    """Search and physical bounds of an effect's searched parameters (search coordinates: log where
    NLParam.log). The physical bounds contain the search bounds."""

    lo: np.ndarray
    hi: np.ndarray
    phys_lo: np.ndarray
    phys_hi: np.ndarray


def bounds(lo, hi, plo=None, phi=None) -> Bounds:
    """Bounds from search (lo, hi) and physical (plo, phi, default the search ones) values."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Bounds(lo, hi, lo if plo is None else np.asarray(plo, float), hi if phi is None else np.asarray(phi, float))


class EffectFit:
    """The protocol (defaults: an effect that adds nothing). ``pb``: the Problem; ``parent``: the fit
    this effect is added to (its optimum is the start of the joint fit); ``v``: the effect's part of
    the search vector; ``ctx``: the model's hysteresis rate ``a``, ``drive``, ``width`` and ``extra``."""

    name: str = ""
    flexible: bool = False          # a bank that fits almost anything slow (chosen last among equals)
    signed_gains: bool = False      # its shared columns' gains have the static gain's sign (or are 0)
    stage_first: bool = False       # fit the effect's own parameters first, the parent's held
    hold_rate: bool = False         # the joint refinement keeps the hysteresis rate a
    max_nfev: int = 40
    refine: int = 1                 # how many of guess()'s starts are refined
    reopens_mechanics: bool = False  # a drive path whose lag a dynamic fit without it bends the first mode
    #                                  into: the mechanics of a quasi-static first look are judged with it
    refits_nuisances: bool = False  # shapes the response near 0.45 fs, where the u->x timing and x's low-pass
    #                                  act: fitted with them refitted (diagnose/nuisance.refit_nuisances)

    def setup(self, pb: Problem) -> dict:
        return {}

    def chunk_data(self, data: dict, rec: int) -> dict:
        """The data of a one-record chunk of record ``rec`` (long records, whole_record)."""
        return data

    def admissible(self, pb: Problem) -> str | None:
        """Why the effect cannot be fitted to this problem (None: it can)."""
        return None

    def nl_params(self, pb: Problem) -> list[NLParam]:
        return []

    def bounds(self, pb: Problem, parent: Fit) -> Bounds:
        return bounds([], [])

    def guess(self, pb: Problem, parent: Fit, b: Bounds) -> list[tuple[np.ndarray, dict]]:
        """Start vectors (the whole search vector: the parent's optimum, then the effect's start) with
        the effect's discrete settings; the best ``refine`` of them are refined."""
        return [(np.r_[parent.nl, 0.5 * (b.lo + b.hi)], {})]

    def k_added(self, pb: Problem) -> int:
        return len(self.nl_params(pb))

    # how the effect changes the model
    def drive(self, pb: Problem, v: np.ndarray, extra: dict) -> tuple[int, float] | None:
        """(whole-sample delay, amplifier bandwidth [Hz][, u->x delay [fine steps], u held: replace the
        record's fitted timing]) of the drive path, or None (unchanged)."""
        return None

    def width(self, pb: Problem, v: np.ndarray) -> float:
        return 0.0

    def shared_columns(self, pb: Problem, rec: int, v: np.ndarray, ctx: dict) -> np.ndarray | None:
        return None

    def shared_names(self, pb: Problem) -> list[str]:
        return []

    def own_columns(self, pb: Problem, rec: int, v: np.ndarray, ctx: dict) -> np.ndarray | None:
        return None

    def own_names(self, pb: Problem) -> list[str]:
        return []

    def sparse(self, pb: Problem):
        """(sparse (n, m) block over all records, its names) or None."""
        return None

    def sparse_names(self, pb: Problem) -> list[str]:
        return []

    def determined_gains(self, pb: Problem) -> list[str]:
        """Linear coefficients of which at least one must be determined (else rank-deficient)."""
        return []

    def bound_is_value(self, label: str, side: str, extra: dict) -> bool:
        """A bound that is the parameter's value (not a limit of the search)."""
        return False

    def params(self, pb: Problem, v: np.ndarray, extra: dict) -> dict[str, float]:
        return {}

    def confounded(self, pb: Problem, cand: Fit, parent: Fit) -> str:
        """Why the fitted effect cannot be told from something else the record shows ("": it can)."""
        return ""

    def result(self, pb: Problem, f: Fit):
        """The effect's typed result (analysis/diagnosis.py) from a fit whose spec holds it."""
        raise NotImplementedError

    def leftover(self, result) -> tuple[float, str]:
        """(RMS [m] the fitted effect leaves by construction, what it is): 0 for an effect whose model
        is the whole effect."""
        return 0.0, ""

    def __repr__(self) -> str:
        return f"<fit of {self.name}>"


def grid_best(pb: Problem, spec, starts: list[np.ndarray], extra: dict) -> np.ndarray:
    """The start of ``starts`` with the smallest identification residual (linear solves only)."""
    sse = [float(np.sum(pb.residual_ident(spec, s, extra) ** 2)) for s in starts]
    return starts[int(np.argmin(sse))]
