"""The sample-rate rule of the rate study (configs/sweep_rate.toml states the same numbers).

At a control rate f_s the truth plant keeps its grid of 200 kHz (substeps = 200 kHz / f_s) and the
reconstruction and anti-aliasing filters sit at min(8 kHz, 0.4 f_s): the default 8 kHz where the
Nyquist frequency allows, else 0.8 of it (10 kHz: 4 kHz). The computation delay stays one sample
(the DAC is written at the next interrupt), so the rate's own share of the latency budget
(experiments/latency.py) is 1.5 T: 30 us at 50 kHz, 75 us at 20 kHz, 150 us at 10 kHz; the filters add
28 us each at 8 kHz (56 us at 4 kHz) and the plant grid adds nothing (the truth keeps 200 kHz).
"""

from __future__ import annotations

from ..config import Config, from_dict

PLANT_GRID_HZ = 200_000.0
FILTER_HZ = 8000.0
FILTER_NYQUIST_FRACTION = 0.4


def rate_fields(fs: float) -> dict[str, float]:
    """The config fields the rule sets at control rate fs [Hz]."""
    fc = min(FILTER_HZ, FILTER_NYQUIST_FRACTION * fs)
    return {"daq.sample_rate_hz": fs, "daq.substeps": int(round(PLANT_GRID_HZ / fs)),
            "daq.reconstruction.cutoff_hz": fc, "daq.anti_aliasing.cutoff_hz": fc}


def at_rate(cfg: Config, fs: float) -> Config:
    """``cfg`` at control rate fs [Hz] by the rule of this module."""
    d = cfg.model_dump()
    for path, v in rate_fields(fs).items():
        cur = d
        *head, last = path.split(".")
        for p in head:
            cur = cur[p]
        cur[last] = v
    return from_dict(d, f"{cfg.name} at {fs:g} Hz")
