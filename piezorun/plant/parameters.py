"""Physical parameters of the stage in SI units, built from a validated config
(:meth:`StageParams.from_config`; config sits below plant/ and does not import it)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..closed_forms import kq_cycle, modified_from_original, operating_kq as _operating_kq, static_gain, vanishing_loop_gain

if TYPE_CHECKING:
    from ..config import Config


@dataclass(frozen=True, kw_only=True)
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
        """The stage of ``cfg`` in SI (Table 3's charges scaled from ``hysteresis.charge_unit`` to C)."""
        p, h = cfg.plant, cfg.hysteresis
        s = h.coulombs_per_unit
        return cls(
            b0=p.b0, b0bar=p.b0bar, a0=p.a0, a0bar=p.a0bar, a1=p.a1, Ca=p.Ca, Ka=p.Ka,
            alpha=h.alpha, beta=h.beta * s, gamma=h.gamma * s, qh0=h.qh0 * s,
        )

    @property
    def abc(self) -> tuple[float, float, float]:
        """(a [1/V], b [C/V], c [C/V]) of (15) via map (16)."""
        return modified_from_original(self.alpha, self.beta, self.gamma)

    @property
    def a(self) -> float:
        """Hysteresis rate a = alpha of (15) [1/V]."""
        return self.abc[0]

    @property
    def b(self) -> float:
        """b = (gamma - alpha beta)/alpha of (15) [C/V]."""
        return self.abc[1]

    @property
    def c(self) -> float:
        """c = gamma/alpha of (15) [C/V]."""
        return self.abc[2]

    @property
    def qh_bound(self) -> float:
        """||q_h||_inf = b/a [C] (section 4)."""
        a, b, _ = self.abc
        return b / a

    @property
    def resonance_hz(self) -> float:
        """Undamped natural frequency sqrt(a0bar)/(2 pi) of (6) [Hz]."""
        return math.sqrt(self.a0bar) / (2 * math.pi)

    @property
    def damping(self) -> float:
        """Damping ratio a1/(2 sqrt(a0bar)) of (6) [-]."""
        return self.a1 / (2 * math.sqrt(self.a0bar))

    def static_gain(self, kq: float) -> float:
        """Static gain b0bar K_q / a0bar of (6) + (15) linearised with sensitivity K_q [m/V]."""
        return static_gain(self.b0bar, kq, self.a0bar)

    @property
    def small_signal_gain(self) -> float:
        """Static gain for a vanishing loop, b0bar (c - b)/a0bar = b0bar beta/a0bar [m/V]:
        K_q of (19) tends to c - b = beta as the loop shrinks."""
        return vanishing_loop_gain(self.static_gain(self.c), self.static_gain(self.b))

    def kq(self, u_min: float, u_max: float) -> float:
        """K_q of (19) on the periodic loop between u_min and u_max [V] [C/V]."""
        return kq_cycle(u_min, u_max, *self.abc)

    def operating_kq(self, y_min: float, y_max: float, iterations: int = 50) -> tuple[float, float, float]:
        """K_q of (19) for the loop a triangle between y_min and y_max [m] drives (a fixed point,
        closed_forms.operating_kq). Returns (K_q [C/V], u_min, u_max [V])."""
        return _operating_kq(y_min, y_max, b0bar=self.b0bar, a0bar=self.a0bar, alpha=self.alpha, beta=self.beta,
                             gamma=self.gamma, iterations=iterations)

    def operating_gain(self, y_min: float, y_max: float) -> float:
        """Static gain b0bar K_q / a0bar on the loop between y_min and y_max [m] [m/V]."""
        return self.static_gain(self.operating_kq(y_min, y_max)[0])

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
    """K_q of (19) for the loop a triangle between y_min and y_max [m] drives: ``p.operating_kq``."""
    return p.operating_kq(y_min, y_max, iterations)
