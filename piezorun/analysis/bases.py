"""Fit bases of the diagnosis: the columns an augmented model adds to the paper's model [-].

Used only by the fit (analysis/model.py, analysis/diagnose/); each effect's own basis lives in its
module (piezorun/effects/<name>.py, the fit side); here the charge of the rate term, which needs the
plant's hysteresis kernel (effects/ sits below plant).
"""

from __future__ import annotations

import numpy as np

from ..effects.creep import creep_bank  # noqa: F401  (each effect's basis lives in its module)
from ..effects.drift import drift_basis  # noqa: F401
from ..plant.hysteresis import qh_path_rate


def rate_charge_columns(uf: np.ndarray, h: float, width: float, a: float) -> np.ndarray:
    """Fine-grid charge columns [u_act, h1, h0] of rate-dependent hysteresis (plant/effects.py): h1 the
    q_h path of (15) with b = 1 widened by (1 + width |du/dt|) [width s/V] on each interval of the
    grid of step h [s], q_h0 = 0; h0 = exp(-a sum|du|) the decay of q_h0 (the rate term leaves it)."""
    uf = np.ascontiguousarray(uf, dtype=float)
    out = np.empty((len(uf), 3))
    out[:, 0] = uf
    out[:, 1] = qh_path_rate(uf, 0.0, a, 1.0, width, h)
    np.exp(-a * np.cumsum(np.abs(np.diff(uf, prepend=uf[0]))), out=out[:, 2])
    return out


