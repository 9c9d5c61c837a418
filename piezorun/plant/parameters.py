"""Physical parameters of the stage in SI units, derived once from a validated config."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..config import Config, charge_scale
from .hysteresis import modified_from_original


@dataclass(frozen=True)
class StageParams:
    """Table 1 and Table 3 in SI (charge in C), with the derived quantities of sections 2-4."""

    b0: float      # m/(s^2 V)
    b0bar: float   # m/(s^2 C)
    a0: float      # 1/s^2
    a0bar: float   # 1/s^2
    a1: float      # 1/s
    Ca: float      # F
    Ka: float      # C/m (= N/V)
    alpha: float   # 1/V
    beta: float    # C/V
    gamma: float   # C/V^2
    qh0: float     # C

    @classmethod
    def from_config(cls, cfg: Config) -> "StageParams":
        p, h = cfg.plant, cfg.hysteresis
        s = charge_scale(h.charge_unit)
        return cls(
            b0=p.b0, b0bar=p.b0bar, a0=p.a0, a0bar=p.a0bar, a1=p.a1, Ca=p.Ca, Ka=p.Ka,
            alpha=h.alpha, beta=h.beta * s, gamma=h.gamma * s, qh0=h.qh0 * s,
        )

    @property
    def abc(self) -> tuple[float, float, float]:
        """(a [1/V], b [C/V], c [C/V]) of (15) via map (16)."""
        return modified_from_original(self.alpha, self.beta, self.gamma)

    @property
    def qh_bound(self) -> float:
        """||q_h||_inf = b/a [C] (section 4)."""
        a, b, _ = self.abc
        return b / a

    @property
    def charge_gain_linear(self) -> float:
        """C_a + K_a G(0) of (17), with G(0) = b0/a0 [C/V]."""
        return self.Ca + self.Ka * self.b0 / self.a0

    @property
    def a0bar_from_7(self) -> float:
        """a0bar implied by (7): a0 + b0 K_a / C_a [1/s^2]."""
        return self.a0 + self.b0 * self.Ka / self.Ca

    @property
    def b0bar_from_7(self) -> float:
        """b0bar implied by (7): b0 / C_a [m/(s^2 C)]."""
        return self.b0 / self.Ca

    @property
    def a0bar_prime(self) -> float:
        """Reduced-model pole a0bar' = sqrt(a0bar) [1/s] (section 4.1)."""
        return math.sqrt(self.a0bar)


def operating_kq(p: StageParams, y_min: float, y_max: float, iterations: int = 50) -> tuple[float, float, float]:
    """K_q of (19) for the loop a triangle between y_min and y_max [m] drives.

    The voltage range follows from the static gain b0bar K_q / a0bar, which itself
    depends on K_q: a fixed point, found by iteration. Returns (K_q [C/V], u_min, u_max [V]).
    """
    from .hysteresis import kq_cycle

    a, b, c = p.abc
    kq = p.beta
    for _ in range(iterations):
        g = p.b0bar * kq / p.a0bar
        um, uM = y_min / g, y_max / g
        kq = kq_cycle(um, uM, a, b, c)
    return kq, um, uM
