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
# The ISS's reduced model (24) already anticipates 1/a0bar' = 92 us (latency.iss_lead), so its preview
# is only the rest of the chain's latency, never negative (latency.preview: none at 50 kHz, where the
# rest is -14 us; one sample at 20 and 10 kHz).
PREVIEW = (
    Scenario("ff_hc_preview", "FF + HC, reference ahead by the chain's latency", False, True, None, preview=True),
    Scenario("iss_hc_preview", "ISS + HC, reference ahead by the latency its model does not anticipate", True, True,
             None, preview=True),
)
# the Table 4 scenario whose paper value a preview row is compared with
PREVIEW_OF = {"ff_hc_preview": "ff_hc", "iss_hc_preview": "iss_hc"}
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
