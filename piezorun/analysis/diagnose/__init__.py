"""`piezorun diagnose`: fit the paper's model to measured runs, test the residual, find the missing effects.

The package, stage by stage (``diagnose()`` in pipeline.py runs them in this order):

1. problem.py, the fit problem: first look (analysis/frequency_response.py: resonance, damping,
   static gain from the record's own frequency response or ARX poles), the model choice (dynamic,
   or quasi-static when the drive stays far below the first resonance or the sample rate is below
   2.5x it), the identification / validation blocks incommensurate with the drive's periods
   (analysis/validation.py), the start-up transient left out of both, the design of any model (the
   nominal one plus a spec of effects) and its variable-projection fit; the nominal fit (6) + (15) +
   sensor offset within physical bounds (F_MIN_HZ .. 0.45 fs, ZETA_BOUNDS, the hysteresis rate over
   A_DECADES decades around 1.5 / range of u); ``degenerate``: why a candidate cannot be told from
   its parent (a parameter at a bound, cancelling columns, a rank-deficient Jacobian, a change
   within the parent's tangent space).
2. the candidates: each effect's fit side, in its module piezorun/effects/<name>.py (``Fit``, the protocol of
   effects/_fit.EffectFit: admissible, its
   searched parameters with search and physical bounds, a guess from the data, how it changes the
   model, k, its typed result); the registry lists them (effects.fit_candidates); probe.py holds the
   static-function probe, which is not an effect.
3. selection.py, forward selection: from the nominal fit, each round fits every admissible remaining
   effect jointly with those chosen, from the parent's optimum; one is added per round (at most 3).
4. decision.py, the decision as pure functions of the scores: BIC N ln(RSS/N) + k ln N, a gain of at
   least BIC_MIN_GAIN and MIN_EXCESS_SHARE of the excess over the noise floor (analysis/noise.py) to
   name an effect; the static probe; the verdict (none / the chosen names / unexplained).
5. long.py, long records (over LONG_SAMPLES samples): fitted on segments spread over the record,
   every candidate scored on all samples in chunks.
"""

from ..diagnosis import AugmentedModel, Creep, Diagnosis, StageModel  # noqa: F401
from ..frequency_response import first_look  # noqa: F401
from . import decision, long, probe, problem, selection  # noqa: F401
from .decision import BIC_MIN_GAIN, MIN_EXCESS_SHARE, NOISE_FACTOR_NONE, NOISE_FACTOR_OK  # noqa: F401
from .probe import STATIC  # noqa: F401
from .long import LONG_SAMPLES, Subset, long_subset, whole_record  # noqa: F401
from .pipeline import diagnose, write_json  # noqa: F401
from .problem import (  # noqa: F401
    F_MAX_FS, NOMINAL, Fit, Problem, _bounds_nominal, _cancellation, degenerate, fit_nominal,
)
from .selection import fit_effect, select  # noqa: F401


def by_name(name: str):
    """The fit side of a registered effect (its module's ``FIT``), or the static probe."""
    from ... import effects as fx

    return STATIC if name == STATIC.name else fx.get(name).module.FIT
