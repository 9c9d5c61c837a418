"""The four Table 4 scenarios, their rows with preview, and the section 9 parameter-error study."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Scenario:
    """One experiment of section 7.2; ``paper_rms`` is Table 4's value [m] (None: not in Table 4)."""

    name: str
    label: str
    use_iss: bool
    use_hc: bool
    paper_rms: float | None
    # section 9 study: estimates start (and stay) at truth * (1 + parameter_error), no identification
    parameter_error: float | None = None
    # the reference is aimed ahead by the chain's known latency (experiments/latency.py): not in the paper
    preview: bool = False


TABLE4 = (
    Scenario("ff", "Feed forward", False, False, 2.43e-2 * 1e-6),
    Scenario("ff_hc", "Feed forward and hysteresis compensation", False, True, 1.53e-3 * 1e-6),
    Scenario("iss", "ISS controller", True, False, 5.49e-3 * 1e-6),
    Scenario("iss_hc", "ISS controller and hysteresis compensation", True, True, 1.55e-3 * 1e-6),
)
# Beside the paper's scenarios: the scan is known in advance, so the board may aim the reference
# ahead by the latency of its own chain (its nominal budget, experiments/latency.py, in whole samples).
# Only for FF+HC: the ISS+HC with preview (Scenario("iss_hc_preview", ..., True, True, None, preview=True))
# loses its true-position accuracy at 20 and 10 kHz (3.1 / 5.3 nm against 1.1 / 2.9 nm without; the
# measured error does not show it), not understood yet.
PREVIEW = (
    Scenario("ff_hc_preview", "FF + HC, reference ahead by the chain's latency", False, True, None, preview=True),
)
RUN = TABLE4 + PREVIEW   # what `piezorun run` runs by default
NAMES = tuple(s.name for s in RUN)


def by_name(name: str) -> Scenario:
    for s in RUN:
        if s.name == name:
            return s
    raise KeyError(name)


def parameter_error_study(error: float) -> tuple[Scenario, ...]:
    """Section 9: the compensated scenarios with exact and with erroneous frozen estimates."""
    pct = f"{error * 100:g} %"
    return (
        Scenario("ff_hc_exact", "FF + HC, exact estimates", False, True, None, 0.0),
        Scenario("ff_hc_err", f"FF + HC, {pct} estimate error", False, True, None, error),
        Scenario("iss_hc_exact", "ISS + HC, exact estimates", True, True, None, 0.0),
        Scenario("iss_hc_err", f"ISS + HC, {pct} estimate error", True, True, None, error),
    )
