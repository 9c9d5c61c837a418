"""Many-seed check of `piezorun diagnose` on measured runs with undeclared effects: confusion matrices.

    python benchmarks/bench_diagnose.py [--seeds 10] [--short] [--stages N] [--null-seeds 10] [--compound N] [--fsm] [--write]
    python benchmarks/bench_diagnose.py --long 3600 [--long-steps 4]    # time and memory against length

1. The paper's stage (configs/measured_run.toml): for every effect of the library, plus null runs
   (no effect) and an effect outside the library (a quadratic sensor nonlinearity), measured runs
   are simulated with random plausible parameters, written to CSV, and diagnosed from the file alone.
2. Synthetic stages unlike the paper's (tests/synthetic_stages.py: first resonance 0.5-3.5 kHz,
   damping 0.01-0.08, static gain x0.3-3, Duhem x0.6-1.6; 5/10/20 kHz; slow sines, a 5 Hz
   triangle, the mixed design; with and without current): a confusion matrix over the same
   truths (second mode and drive lag only where the drive resolves the mechanics), the nominal
   fit's worst error over the parameters it calls identified, and null runs over --null-seeds.
3. --compound N (issue 22 item 5): N synthetic stages per pair of a plant-side effect (creep, second
   mode, drive lag, rate-dependent hysteresis) and a sensor-side one (drift, mains pickup), on units
   unlike the paper's; the sensor-side effect is added to the simulated x as the chain adds it
   (plant/effects.displacement_disturbance at the samples: the interferometer reads x1 + d). Every
   run of every section is tallied per effect: recall (the truth's effects among those named, in
   diagnosis.json's ``effects``) and false positives (named, not in the truth).
4. --fsm: the real fine-steering-mirror record (/work/shared/data/fsm, or $PIEZORUN_FSM): each
   diagonal input/output pair of realisation 0 diagnosed; the fitted first resonance beside the
   data's own frequency-response peak, and the noise estimator used (the periods).
5. --long SECONDS (issue 14 item 10): diagnose at 10 kHz on records of SECONDS / 4^k, k = steps-1 .. 0
   (each in its own process): wall time and peak resident memory (ru_maxrss) of ``diagnose`` per length,
   to show time linear in the length and bounded memory: per length the time per sample, the
   ratio (time ratio / length ratio, 1 when linear) and the marginal time per added sample against
   the previous length. The record (tests/synthetic_stages.long_record): whole periods of a
   simulated 5 Hz triangle run (a stage like the paper's, no effect) repeated to the length, with
   fresh white sensor noise of the run's own level on each copy (simulating 36 M samples of the
   chain would take longer than the diagnosis). 3600 s = 36 M samples; if that is too long for a
   machine, run a shorter SECONDS and extrapolate from the marginal time (say so). Children run
   with one BLAS thread.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezorun import config  # noqa: E402
from piezorun.analysis.diagnose import diagnose  # noqa: E402
from piezorun.analysis.measured import read_run, write_csv  # noqa: E402
from piezorun.experiments.simulate import random_effect, simulate_run, with_effect  # noqa: E402
from tests.synthetic_stages import (  # noqa: E402
    DRIVES, RATES, fitted_values, long_record, random_stage, stage_config, truth_values,
)

# the new truth last: every other truth keeps its seeds (TRUTHS.index) and its drive
TRUTHS = ["none", "creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance", "sensor_quadratic",
          "rate_dependent_hysteresis"]
ANSWERS = ["none", "creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance",
           "rate_dependent_hysteresis", "unexplained"]
EXPECTED = {"sensor_quadratic": "unexplained"}
FSM = Path(os.environ.get("PIEZORUN_FSM", "/work/shared/data/fsm"))


LIBRARY = ["creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance", "rate_dependent_hysteresis"]
PLANT_SIDE = ["creep", "second_resonance", "actuator_dynamics", "rate_dependent_hysteresis"]
SENSOR_SIDE = ["drift", "periodic_disturbance"]
TALLY: list[tuple[set, list]] = []      # (truth effects, named effects) of every run


def named_effects(res) -> list[str]:
    """The effects a diagnosis named, in order (an older diagnosis without ``effects``: its one effect)."""
    got = [e.effect for e in getattr(res, "effects", None) or []]
    if not got and res.effect in LIBRARY:
        got = [res.effect]
    return got


def _tally(truth: set, res) -> None:
    TALLY.append(({t for t in truth if t in LIBRARY}, named_effects(res)))


def tally_lines() -> list[str]:
    """Per-effect recall and false positives over every run of this benchmark."""
    if not TALLY:
        return []
    lines = ["", "### Per effect, over every run above (recall: named when present; false positive: named when absent)",
             "", "| effect | runs with it | named (recall) | runs without it | named (false positives) |",
             "|---|---|---|---|---|"]
    for e in LIBRARY:
        with_e = [named for truth, named in TALLY if e in truth]
        without = [named for truth, named in TALLY if e not in truth]
        hit = sum(e in n for n in with_e)
        fp = sum(e in n for n in without)
        lines.append(f"| {e} | {len(with_e)} | {hit} ({100 * hit / max(len(with_e), 1):.0f} %) | {len(without)} | {fp} |")
    exact = sum(set(n) == t for t, n in TALLY)
    lines.append(f"\nRuns whose named set equals the truth's library effects exactly: {exact}/{len(TALLY)}")
    return lines


def sensor_signal(effect: dict, n: int, h: float, rng) -> np.ndarray:
    """The displacement a sensor-side effect adds to x at n samples of step h [m] (the chain's own)."""
    try:
        from piezorun import effects as fx
        spec = fx.get(effect["name"])
        return spec.module.displacement(spec.Params(**effect), n, h, rng)
    except (ImportError, AttributeError):      # before the effects registry (a checkout of the old layout)
        from types import SimpleNamespace

        from piezorun.plant.effects import displacement_disturbance
        return displacement_disturbance(SimpleNamespace(**effect), n, h, rng)


def compound_stages(args, tmp) -> list[str]:
    """Each plant-side effect with each sensor-side one on synthetic stages (module docstring, item 3)."""
    lines = ["", f"### Compound stages ({args.compound} per pair; synthetic units unlike the paper's, mixed design)", "",
             "| stage | plant-side | sensor-side | fs [Hz] | named (in order) | verdict | both named |", "|---|---|---|---|---|---|---|"]
    both = total = 0
    for k in range(args.compound):
        for p in PLANT_SIDE:
            for sname in SENSOR_SIDE:
                rng = np.random.default_rng(40_000 + 97 * k + 7 * PLANT_SIDE.index(p) + SENSOR_SIDE.index(sname))
                stage = random_stage(rng)
                fs = RATES[(k + PLANT_SIDE.index(p)) % 3]
                eff = synthetic_effect(p, stage, fs, rng)
                if eff is None:
                    continue
                cfg = stage_config(stage, fs=fs, drive="mixed", current=bool(k % 2), scale=0.5 if args.short else 1.0,
                                   effect=eff, seed=800 + k)
                cols, _ = simulate_run(cfg)
                sens = random_effect(sname, rng)
                cols = dict(cols, x=cols["x"] + sensor_signal(sens, len(cols["x"]), 1.0 / fs, rng))
                path = Path(tmp) / "compound.csv"
                write_csv(path, cols)
                res = diagnose(read_run(path))
                _tally({p, sname}, res)
                got = named_effects(res)
                ok = p in got and sname in got
                both += ok
                total += 1
                lines.append(f"| {k} | {p} | {sname} | {fs:.0f} | {', '.join(got) or '-'} | "
                             f"{getattr(res, 'verdict', '') or res.effect} | {'yes' if ok else 'no'} |")
                print(f"compound {k} {p:26s} + {sname:20s} {fs:6.0f} Hz: {', '.join(got) or res.effect}", flush=True)
    lines.append(f"\nBoth effects named in {both}/{total} compound runs.")
    return lines


def _table(title: str, counts, cuts, n_of) -> list[str]:
    lines = [f"### {title}", "", "| truth \\ answer | " + " | ".join(ANSWERS) + " | correct | median cut |",
             "|---|" + "---|" * (len(ANSWERS) + 2)]
    for t in counts:
        want = EXPECTED.get(t, t)
        row = [str(counts[t][a]) for a in ANSWERS]
        med = f"{np.median(cuts[t]):.2f}x" if cuts[t] else "-"
        lines.append(f"| {t} | " + " | ".join(row) + f" | {counts[t][want]}/{n_of[t]} | {med} |")
    return lines


def _diagnose_cfg(cfg, tmp):
    cols, tr = simulate_run(cfg)
    path = Path(tmp) / "run.csv"
    write_csv(path, cols)
    return diagnose(read_run(path)), tr


def paper_stage(args, tmp) -> list[str]:
    base = config.load(ROOT / "configs" / "measured_run.toml")
    if args.short:
        d = base.model_dump()
        for seg in d["measurement"]["excitation"]:
            seg["duration"] /= 2
        base = config.from_dict(d)
    counts = {t: {a: 0 for a in ANSWERS} for t in TRUTHS}
    cuts = {t: [] for t in TRUTHS}
    for truth in TRUTHS:
        for seed in range(args.seeds):
            rng = np.random.default_rng(10_000 + seed)
            res, _ = _diagnose_cfg(with_effect(base, random_effect(truth, rng), 500 + seed), tmp)
            counts[truth][res.effect] += 1
            _tally({truth}, res)
            cuts[truth].append(res.residual_rms_before / res.residual_rms_after)
            print(f"paper {truth:22s} seed {seed}: {res.effect:22s} cut {cuts[truth][-1]:6.2f}x", flush=True)
    return _table("The paper's stage (configs/measured_run.toml)", counts, cuts, {t: args.seeds for t in TRUTHS})


def synthetic_effect(truth: str, stage: dict, fs: float, rng) -> dict | None:
    """An effect for a synthetic stage (None where the stage or the rate cannot carry it)."""
    if truth == "second_resonance":
        f2 = stage["f1"] * rng.uniform(1.4, 2.5)
        if f2 > 0.4 * fs:
            return None
        return {"name": truth, "resonance_hz": float(f2), "resonance_zeta": float(rng.uniform(0.01, 0.04)),
                "resonance_gain": float(rng.uniform(0.05, 0.15))}
    return random_effect(truth, rng)


def synthetic_stages(args, tmp) -> list[str]:
    counts = {t: {a: 0 for a in ANSWERS} for t in TRUTHS}
    cuts = {t: [] for t in TRUTHS}
    n_of = {t: 0 for t in TRUTHS}
    worst, unidentified, models = [], {}, {"dynamic": 0, "quasi_static": 0}
    for k in range(args.stages):
        for truth in TRUTHS:
            rng = np.random.default_rng(20_000 + 97 * k + TRUTHS.index(truth))
            stage = random_stage(rng)
            fs, drive = RATES[k % 3], DRIVES[(k + TRUTHS.index(truth)) % 4]
            if truth in ("second_resonance", "actuator_dynamics", "rate_dependent_hysteresis"):
                drive = "mixed"           # only a drive that resolves the mechanics (or two drive rates) can show them
            eff = synthetic_effect(truth, stage, fs, rng)
            if eff is None:
                continue
            cfg = stage_config(stage, fs=fs, drive=drive, current=bool(k % 2), scale=0.5 if args.short else 1.0,
                               effect=eff, seed=700 + k)
            res, tr = _diagnose_cfg(cfg, tmp)
            counts[truth][res.effect] += 1
            _tally({truth}, res)
            n_of[truth] += 1
            cuts[truth].append(res.residual_rms_before / res.residual_rms_after)
            models[res.model] += 1
            if truth == "none":
                worst.append(_worst_identified(res, tr, unidentified))
            print(f"stage {k} {truth:22s} {fs:6.0f} Hz {drive:13s} f1 {stage['f1']:6.0f} Hz: {res.effect:22s} "
                  f"({res.model}) cut {cuts[truth][-1]:6.2f}x", flush=True)
    lines = _table(f"Synthetic stages ({args.stages} stages per truth; f1 0.5-3.5 kHz, 5/10/20 kHz, "
                   "slow sines / 5 Hz triangle / mixed design)", counts, cuts, n_of)
    if worst:
        lines += ["", f"Null runs: worst relative error of the parameters the fit calls identified: "
                      f"median {np.median(worst) * 100:.3g} %, max {np.max(worst) * 100:.3g} %; not identified "
                      f"(count of runs): {unidentified or '-'}; models fitted: {models}"]
    return lines


def _worst_identified(res, tr, unidentified: dict) -> float:
    """Worst relative error of the parameters the nominal fit calls identified; counts the others
    into ``unidentified``."""
    tv, fv = truth_values(tr), fitted_values(res.nominal)
    for p in res.not_identified:
        unidentified[p] = unidentified.get(p, 0) + 1
    return max(abs(fv[p] / tv[p] - 1) for p in fv if p not in res.not_identified)


def synthetic_nulls(args, tmp) -> list[str]:
    answers, worst, unidentified = {}, [], {}
    for seed in range(args.null_seeds):
        rng = np.random.default_rng(30_000 + seed)
        stage = random_stage(rng)
        fs, drive = RATES[seed % 3], DRIVES[seed % 4]
        cfg = stage_config(stage, fs=fs, drive=drive, current=bool(seed % 2), scale=0.5 if args.short else 1.0,
                           seed=900 + seed)
        res, tr = _diagnose_cfg(cfg, tmp)
        answers[res.effect] = answers.get(res.effect, 0) + 1
        _tally(set(), res)
        worst.append(_worst_identified(res, tr, unidentified))
        print(f"null seed {seed} {fs:6.0f} Hz {drive:13s} f1 {stage['f1']:6.0f} Hz: {res.effect} ({res.model}); "
              f"worst identified parameter {worst[-1] * 100:.3g} %", flush=True)
    return ["", f"Null runs of synthetic stages over {args.null_seeds} seeds: "
                f"{', '.join(f'{k} {v}' for k, v in sorted(answers.items()))} "
                f"(`none` in {answers.get('none', 0)}/{args.null_seeds}); worst relative error of the parameters "
                f"the fit calls identified: median {np.median(worst) * 100:.3g} %, max {np.max(worst) * 100:.3g} %; "
                f"not identified (count of runs): {unidentified or '-'}"]


def fsm(tmp) -> list[str]:
    from scipy import signal

    u = np.load(FSM / "u_300mV_train.npy")
    y = np.load(FSM / "y_300mV_train.npy")
    fs = 6400.0
    lines = ["", "### Real record: CubeSpec fine-steering mirror (300 mV, realisation 0, both periods)", "",
             "| pair | FRF dominant peak [Hz] | fitted f1 [Hz] | zeta | at bound | effect | noise [nm] (estimator) | rejected |",
             "|---|---|---|---|---|---|---|---|"]
    for ch in range(3):
        uu, yy = u[:, ch, 0, :].T.reshape(-1), y[:, ch, 0, :].T.reshape(-1)
        f, Puy = signal.csd(uu, yy, fs=fs, nperseg=1024)
        _, Puu = signal.welch(uu, fs=fs, nperseg=1024)
        band = (f > 100) & (f < 2800)
        peak = float(f[band][np.argmax(np.abs(Puy / Puu)[band])])
        path = Path(tmp) / f"fsm_{ch}.csv"
        write_csv(path, {"t": np.arange(len(uu)) / fs, "u": uu, "x": yy})
        res = diagnose(read_run(path))
        st = res.nominal
        rej = "; ".join(f"{k}: {v[:60]}" for k, v in res.rejected.items()) or "-"
        lines.append(f"| u{ch} -> y{ch} | {peak:.0f} | {st.resonance_hz or float('nan'):.0f} | "
                     f"{st.zeta or float('nan'):.3g} | {', '.join(res.at_bound) or '-'} | {res.effect} | "
                     f"{res.noise_rms * 1e9:.3g} ({res.noise_method}) | {rej} |")
        print(lines[-1], flush=True)
    return lines


LONG_FS = 10000.0


def _long_one(seconds: float) -> None:
    """Child process: build the record, then time diagnose and report peak RSS before/after [bytes]."""
    import resource

    run = long_record(seconds, LONG_FS)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    res = diagnose(run)
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"RESULT {len(run.t)} {dt:.3f} {before} {peak} {res.effect}", flush=True)


def long_records(seconds: float, steps: int) -> list[str]:
    import subprocess

    # one BLAS thread per process: on a shared 2-core machine threaded BLAS makes the many small
    # matrix operations of the fit (expm of 2x2 blocks, Gram matrices) up to 200x slower
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    lines = ["", f"### Long records at {LONG_FS:g} Hz (time and peak memory of diagnose against length)", "",
             "| samples | diagnose wall [s] | us / sample | time ratio / length ratio | marginal us / sample "
             "| peak RSS [GB] (record built: [GB]) | effect |",
             "|---|---|---|---|---|---|---|"]
    prev = None
    for k in range(steps - 1, -1, -1):
        sec = seconds / 4**k
        out = subprocess.run([sys.executable, __file__, "--long-one", str(sec)], capture_output=True, text=True,
                             env=env)
        got = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT")]
        if not got:
            lines.append(f"| {int(sec * LONG_FS)} | failed: {out.stderr.strip().splitlines()[-1:]} | | | | | |")
            break
        _, n, dt, before, peak, eff = got[0].split()
        n, dt = int(n), float(dt)
        ratio = slope = "-"
        if prev:
            ratio = f"{(dt / prev[1]) / (n / prev[0]):.2f}"
            slope = f"{1e6 * (dt - prev[1]) / (n - prev[0]):.1f}"
        lines.append(f"| {n} | {dt:.1f} | {1e6 * dt / n:.1f} | {ratio} | {slope} | {int(peak) / 1e9:.2f} "
                     f"({int(before) / 1e9:.2f}) | {eff} |")
        print(lines[-1], flush=True)
        prev = (n, dt)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10, help="seeds per truth on the paper's stage (0: skip)")
    ap.add_argument("--stages", type=int, default=3, help="synthetic stages per truth (0: skip)")
    ap.add_argument("--null-seeds", type=int, default=10, help="null runs of synthetic stages (0: skip)")
    ap.add_argument("--compound", type=int, default=0, help="synthetic stages per plant-side x sensor-side pair (0: skip)")
    ap.add_argument("--fsm", action="store_true", help="also the real fine-steering-mirror record")
    ap.add_argument("--short", action="store_true", help="halve every excitation segment")
    ap.add_argument("--long", type=float, default=0.0, help="long-record case: longest record [s] at 10 kHz")
    ap.add_argument("--long-steps", type=int, default=4, help="lengths SECONDS / 4^k, k < steps")
    ap.add_argument("--long-one", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--write", action="store_true", help="write the matrices to benchmarks/diagnose_confusion.md")
    args = ap.parse_args()
    if args.long_one:
        _long_one(args.long_one)
        return
    if args.long:
        print("\n".join(long_records(args.long, args.long_steps)))
        return
    t0 = time.perf_counter()
    lines = ["# Diagnosis on runs with undeclared effects", "",
             f"Command: `python benchmarks/bench_diagnose.py --seeds {args.seeds} --stages {args.stages} "
             f"--null-seeds {args.null_seeds}{f' --compound {args.compound}' if args.compound else ''}{' --fsm' if args.fsm else ''}{' --short' if args.short else ''} --write`. "
             "Rows: the truth plant's effect (random plausible parameters); columns: what `diagnose` answered from "
             "the file alone. 'cut' is residual RMS before / after on the validation blocks.", ""]
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        if args.seeds:
            lines += paper_stage(args, tmp) + [""]
            n += args.seeds * len(TRUTHS)
        if args.stages:
            lines += synthetic_stages(args, tmp)
            n += args.stages * len(TRUTHS)
        if args.null_seeds:
            lines += synthetic_nulls(args, tmp)
            n += args.null_seeds
        if args.compound:
            lines += compound_stages(args, tmp)
            n += args.compound * len(PLANT_SIDE) * len(SENSOR_SIDE)
        if args.fsm and (FSM / "u_300mV_train.npy").exists():
            lines += fsm(tmp)
            n += 3
    lines += tally_lines()
    dt = time.perf_counter() - t0
    lines.append(f"\n{n} diagnoses in {dt:.0f} s ({dt / max(n, 1):.1f} s each, machine shared)")
    print("\n".join(lines))
    if args.write:
        (ROOT / "benchmarks" / "diagnose_confusion.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
