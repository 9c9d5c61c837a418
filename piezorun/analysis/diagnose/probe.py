"""Not an effect of the library: a static function of the displacement, fitted only to tell a
residual that is one (a sensor's or the actuator's static nonlinearity) apart from the library's
dynamic effects (decision.static_wins)."""

from __future__ import annotations

import numpy as np

from ...effects._fit import EffectFit


STATIC_PROBE = "static_function_of_x"


class StaticProbeFit(EffectFit):
    """Not an effect of the library: Legendre P2, P3 of the parent model's own displacement (scaled
    to [-1, 1] over the records), a static function of x (a sensor's or the actuator's static
    nonlinearity), fitted only to tell such a residual apart from the library's dynamic effects.
    Its columns come from ``extra`` (built from the parent model once: they do not follow the search)."""

    name = STATIC_PROBE
    max_nfev = 10

    def k_added(self, pb):
        return 2

    def guess(self, pb, parent, b):
        m = parent.model
        z = 2 * (m - m.min()) / max(float(np.ptp(m)), 1e-300) - 1
        cols = np.stack([0.5 * (3 * z * z - 1), 0.5 * (5 * z ** 3 - 3 * z)], axis=1)
        return [(parent.nl.copy(), {"static": [np.ascontiguousarray(cols[sl]) for sl in pb.slices]})]

    def shared_columns(self, pb, rec, v, ctx):
        return ctx["extra"][self.name]["static"][rec]

    def shared_names(self, pb):
        return ["static_P2", "static_P3"]

    def result(self, pb, f):
        return None


STATIC = StaticProbeFit()
