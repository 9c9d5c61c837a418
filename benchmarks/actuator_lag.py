"""Why FF+HC on the actuator_dynamics stage (augmented board) tracks better than on the clean stage (issue 23).

``python benchmarks/actuator_lag.py [CONFIG]`` (default configs/table4.toml) runs FF+HC and splits its true
error over the evaluation window into centred, orthogonal offset / gain / lag / residual terms
(experiments/section9.decompose): on the clean stage and on the slow stage (the module's TYPICAL 800 Hz
amplifier + 2-sample delay), nominal and augmented board; then with the estimates frozen at their true
values (no identification) on stages with the delay alone, the slow drive alone (800 and 400 Hz), and the
800 Hz drive on a stage without hysteresis width (gamma = 1.001 alpha beta). Prints one line per run:
RMS [nm], the terms, the final estimate errors [%], the actuator compensator's shares.

Measured (2026-12-21, configs/table4.toml; thread CPU ~1 min after the kernels are cached):

| run (FF+HC) | RMS [nm] | lag [us] | lag term [nm] |
|---|---|---|---|
| clean stage, nominal board | 1.634 | 76.68 | 1.534 |
| slow stage, nominal board | 2.351 | 66.37 | 1.327 |
| slow stage, augmented board | 1.241 | 53.86 | 1.077 |
| clean stage, augmented board (no harm) | 1.634 | 76.67 | 1.533 |
| frozen, clean stage, nominal board | 1.624 | 76.76 | 1.535 |
| frozen, slow stage, augmented | 1.305 | 59.17 | 1.183 |
| frozen, delay alone (10 kHz, 2 samples), augmented | 1.624 | 76.76 | 1.535 |
| frozen, 800 Hz alone (tau_d 183 us), augmented | 1.305 | 59.17 | 1.183 |
| frozen, 400 Hz alone (tau_d 382 us), augmented | 1.040 | 40.52 | 0.810 |
| frozen, no hysteresis width, clean, nominal | 1.655 | 78.42 | 1.568 |
| frozen, no hysteresis width, 800 Hz, augmented | 1.632 | 78.13 | 1.563 |

The delay's aim (the reference 2 samples ahead) is exact; the slow drive's (the feedforward aimed ahead
by tau_d = tau_a - tau_n) is exact on a stage without hysteresis width, and with Table 3's hysteresis
it takes 9.6 % (800 Hz) / 9.5 % (400 Hz) of tau_d off the lag on top: an interaction of the drive's
first-order lag with the hysteresis (the rounded voltage corners turn the branches at another point than
the compensator's model of the sharp command; the exact path is not isolated), which cancels ~18 us of
the board's own 78 us latency. The identification adds ~5 us (alpha +1.1 %, gamma +1.0 % against +0.46 /
+0.40 % on the clean stage).
"""

from __future__ import annotations

import sys

from piezorun.config import from_dict, load
from piezorun.control.effect_compensation import PF_ACT_BLOCK as A
from piezorun.effects.actuator_dynamics import TYPICAL, Params
from piezorun.experiments.plant_effect import frozen, with_plant_effect
from piezorun.experiments.runner import prepare, scenario_errors
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.section9 import decompose
from piezorun.signals import COL

EST = ("alpha_hat", "beta_hat", "gamma_hat", "kq_hat", "b0bar_hat")


def split(label: str, cfg, aug) -> None:
    """Run FF+HC on ``cfg`` (augmented with ``aug``, or nominal) and print its error's terms."""
    loop = prepare(cfg, by_name("ff_hc"), scenario_errors(cfg), augmented=aug)
    loop.advance(len(loop.t))
    log, w = loop.args["log"], loop.window
    d = decompose(log[w, COL["error"]], log[w, COL["yr"]], log[w, COL["dyr"]])
    est = " ".join(f"{k[:-4]} {(log[-1, COL[k]] / loop.truth[k] - 1) * 100:+.2f} %" for k in EST)
    pf = loop.board.PF
    shares = (f"; slow drive's share {pf[A.used_a]:.3f}, delay's share {pf[A.share_d]:.3f}"
              if aug is not None else "")
    print(f"{label:48s} RMS {d.rms * 1e9:.4g} nm: offset {d.offset * 1e9:+.3f} nm, gain {d.gain * 100:+.4f} %, "
          f"lag {d.lag * 1e6:.2f} us ({d.lag_rms * 1e9:.3f} nm), residual {d.residual_rms * 1e9:.3f} nm | {est}{shares}",
          flush=True)


def main(path: str = "configs/table4.toml") -> None:
    cfg = load(path)
    slow = Params(name="actuator_dynamics", **TYPICAL)
    clean, stage = with_plant_effect(cfg, None), with_plant_effect(cfg, slow)
    split("clean stage, nominal board", clean, None)
    split("slow stage, nominal board", stage, None)
    split("slow stage, augmented board", stage, slow)
    split("clean stage, augmented board (no harm)", clean, slow)
    split("frozen, clean stage, nominal board", frozen(clean), None)
    split("frozen, slow stage, augmented", frozen(stage), slow)
    for bw, delay in ((cfg.amplifier.bandwidth_hz, 2), (800.0, 0), (400.0, 0)):
        e = Params(name="actuator_dynamics", actuator_bandwidth_hz=bw, actuator_delay=delay)
        split(f"frozen, {bw:g} Hz + {delay} samples, augmented", frozen(with_plant_effect(cfg, e)), e)
    d = cfg.model_dump()
    d["hysteresis"]["gamma"] = 1.001 * d["hysteresis"]["alpha"] * d["hysteresis"]["beta"]   # b = 0.001 gamma/alpha
    flat = from_dict(d, f"<{cfg.name} without hysteresis width>")
    e = Params(name="actuator_dynamics", actuator_bandwidth_hz=800.0, actuator_delay=0)
    split("frozen, no hysteresis width, clean, nominal", frozen(with_plant_effect(flat, None)), None)
    split("frozen, no hysteresis width, 800 Hz, augmented", frozen(with_plant_effect(flat, e)), e)


if __name__ == "__main__":
    main(*sys.argv[1:2])
