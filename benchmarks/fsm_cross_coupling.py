"""The CubeSpec fine-steering mirror (../shared/data/fsm/, its README) as piezorun records with all three
drives, and what the cross_coupling basis plus a linear main path achieves on it (issue 22 item 5).

``python benchmarks/fsm_cross_coupling.py records OUT_DIR [--level 100|300] [--output K]`` writes one CSV
per realisation (t [s], u [V] = the drive of output K's own piezo, u_2, u_3 [V] = the other two, x [m]
= output K), both periods: ``piezorun diagnose`` reads them (the other drives as ``u_2``, ``u_3``).

``python benchmarks/fsm_cross_coupling.py measure`` fits, per output, x = sum over the three drives of a
direct gain plus ``order`` repetitions of the Kautz basis (effects/cross_coupling.py) on the main path's
mode (the peak of the output's own drive's frequency response, half-power damping), orders by BIC;
trained on 300 mV (6 realisations), tested on 100 mV (3 realisations). Each realisation is simulated
from rest over both periods and scored on the second (steady state, as the benchmark's periods are).
Prints the test RMSE over the three outputs [um] beside the benchmark's linear MIMO models.
``measure --per-amplitude``: trained and tested at 100 mV (leave one realisation out), as the
published linear models per amplitude are.

Measured (2026-12-20, this checkout), test RMSE over the three outputs at 100 mV:

| basis poles | drives | trained on | RMSE [um] |
|---|---|---|---|
| own main mode, orders by BIC (<= 10) | u only | 300 mV | 1.201 |
| own main mode, orders by BIC (<= 10) | u, u_2, u_3 | 300 mV | 0.937 |
| the 3 outputs' main modes, BIC (<= 4) | u, u_2, u_3 | 300 mV | 0.777 |
| 10 FRF modes, order 2 | u only / u, u_2, u_3 | 300 mV | 1.134 / 0.498 |
| 20 FRF modes, order 2 | u, u_2, u_3 | 300 mV | 0.463 (train 0.21-0.34) |
| 20 FRF modes, order 2 | u only / u, u_2, u_3 | 100 mV (leave one out) | 1.116 / 0.131 |

``python benchmarks/fsm_cross_coupling.py diagnose [--level 100|300] [--output K] [--realisation R]`` runs
the diagnosis on records with all three drives. Measured (2026-12-20, branch drate, load ~15 on 2 cores),
output 1, realisation 1, residual RMS on the record's validation blocks (a different number from the test
RMSE below):

| level | nominal [um] | cross_coupling [um] | then | final [um] | paths (repetitions, pole pairs: the first mode + the residual's peaks) | CPU [s] |
|---|---|---|---|---|---|---|
| 100 mV | 1.146 | 0.410 (was 0.891 on the first mode alone) | second_resonance 2.13 kHz | 0.335 | u_2: 2, 16; u_3: 2, 14 | 403 |
| 300 mV | 3.671 | 1.203 | (second_resonance: 29 % of the excess, < 30 %) | 1.203 | u_2: 2, 11; u_3: 2, 17 | 100 |

(the 300 mV row at commit 4c03575, before the peaks were restricted to the excited band; 100 mV there:
0.412 / 0.339 um, 368 s). Most of the CPU time is Problem.solve on the ~140 columns the paths add (1037
solves of 0.23 s at load ~9 in a profile of the 300 mV record).

Published linear MIMO per amplitude: 0.114 um at 100 mV. Trained at 300 mV the resonances sit
elsewhere (amplitude-dependent, the README): the 300 -> 100 mV numbers are not the published setting.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import signal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezorun.analysis.measured import write_csv  # noqa: E402
from piezorun.effects import cross_coupling as cc  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "fsm"
FS = 6400.0
T = 1.0 / FS
PERIOD = 8192
PUBLISHED = {100: 0.114, 200: 0.216, 300: 0.228}     # um, linear MIMO model per amplitude (README)


def load(level: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, y): (realisations, 2 * 8192, 3) [V] and [m], the two periods of each realisation joined."""
    name = "train" if level == 300 else "test"
    u = np.load(DATA / f"u_{level}mV_{name}.npy")
    y = np.load(DATA / f"y_{level}mV_{name}.npy")
    # samples x channel x realisation x period -> realisation x (period, sample) x channel
    return (u.transpose(2, 3, 0, 1).reshape(u.shape[2], -1, 3),
            y.transpose(2, 3, 0, 1).reshape(y.shape[2], -1, 3))


def order_drives(k: int) -> list[int]:
    """Output k's own drive first (u), then the others (u_2, u_3)."""
    return [k] + [j for j in range(3) if j != k]


def records(out: Path, level: int, k: int) -> list[Path]:
    u, y = load(level)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    idx = order_drives(k)
    for r in range(u.shape[0]):
        p = out / f"fsm_{level}mV_y{k + 1}_r{r + 1}.csv"
        t = np.arange(u.shape[1]) * T
        write_csv(p, {"t": t, "u": u[r, :, idx[0]], "u_2": u[r, :, idx[1]], "u_3": u[r, :, idx[2]],
                      "x": y[r, :, k]},
                  comment=f"CubeSpec FSM benchmark (CC BY 4.0, M. Floren, KU Leuven): {level} mV, realisation "
                          f"{r + 1}, output {k + 1}; u = drive {idx[0] + 1}, u_2 = drive {idx[1] + 1}, "
                          f"u_3 = drive {idx[2] + 1}")
        paths.append(p)
    return paths


def main_mode(u: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(f [Hz], zeta [-]) of the peak of y's frequency response to u (steady periods), half-power width."""
    f, Puy = signal.csd(u, y, fs=FS, nperseg=2048)
    _, Puu = signal.welch(u, fs=FS, nperseg=2048)
    H = np.abs(Puy / Puu)
    band = (f > 20) & (f < 0.45 * FS)
    kp = int(np.flatnonzero(band)[np.argmax(H[band])])
    half = H[kp] / np.sqrt(2)
    lo = kp
    while lo > 0 and H[lo] > half:
        lo -= 1
    hi = kp
    while hi < len(H) - 1 and H[hi] > half:
        hi += 1
    return float(f[kp]), float(max((f[hi] - f[lo]) / (2 * f[kp]), 0.005))


def frf_modes(peaks: int) -> list[tuple[float, float]]:
    """(f [Hz], zeta [-]) of the ``peaks`` largest peaks of sum |G_kj| of the record's own multi-
    realisation frequency response (per line G = Y U^+ over the 6 realisations of the 300 mV set,
    steady period), half-power damping: the mirror's modes, every output's."""
    from scipy.signal import find_peaks

    u = np.load(DATA / "u_300mV_train.npy")[:, :, :, 1]
    y = np.load(DATA / "y_300mV_train.npy")[:, :, :, 1]
    U, Y = np.fft.rfft(u, axis=0), np.fft.rfft(y, axis=0)
    f = np.fft.rfftfreq(PERIOD, T)
    S = np.array([np.abs(Y[k] @ np.linalg.pinv(U[k])).sum() for k in range(len(f))])
    S = np.convolve(S, np.ones(5) / 5, mode="same")
    band = (f > 20) & (f < 2900)          # the multisine reaches 3 kHz; its edge line is not a mode
    idx, _ = find_peaks(np.where(band, S, 0.0), distance=20)
    out = []
    for kp in idx[np.argsort(S[idx])[::-1][:peaks]]:
        half, lo, hi = S[kp] / np.sqrt(2), kp, kp
        while lo > 0 and S[lo] > half:
            lo -= 1
        while hi < len(S) - 1 and S[hi] > half:
            hi += 1
        out.append((float(f[kp]), float(max((f[hi] - f[lo]) / (2 * f[kp]), 0.005))))
    return out


def measure(max_order: int = 10, single: bool = False, modes: str = "main", orders: int | None = None,
            peaks: int = 10) -> dict:
    """``modes``: "main" the output's own main-path mode; "all" the three outputs' main modes (the
    mirror's modes: each output sees all of them); "frf" the ``peaks`` largest peaks of the record's
    multi-realisation frequency response. ``orders``: the same for every drive, else by BIC."""
    u_tr, y_tr = load(300)
    u_te, y_te = load(100)
    steady = np.arange(2 * PERIOD) >= PERIOD
    found = [main_mode(u_tr[:, steady, j].ravel(), y_tr[:, steady, j].ravel()) for j in range(3)]
    frf_set = frf_modes(peaks) if modes == "frf" else []
    err2, n, report = 0.0, 0, []
    for k in range(3):
        idx = order_drives(k)[:1] if single else order_drives(k)
        ur = u_tr[:, :, idx]
        f0, z0 = found[k]
        if modes == "main":
            poles = cc.mode_poles(f0, z0, T)
        else:
            poles = sum((cc.mode_poles(f, z, T) for f, z in (found if modes == "all" else frf_set)), [])
        # the realisations stacked: each filtered from rest, fitted on its steady period
        mask = np.tile(steady, u_tr.shape[0])
        # the filters must restart per realisation: fit on stacked columns built per realisation
        res, _, info = _fit_stacked(ur, y_tr[:, :, k], poles, mask, max_order,
                                    None if orders is None else [orders] * len(idx))
        pred = np.stack([res.contribution(u_te[r][:, idx]) for r in range(u_te.shape[0])])
        e = (pred - y_te[:, :, k])[:, steady]
        err2 += float(np.sum(e ** 2))
        n += e.size
        fit_rmse = np.sqrt(info["rss"] / info["samples"])
        report.append({"output": k + 1, "mode_hz": f0, "zeta": z0, "orders": [p.order for p in res.paths],
                       "test_rmse_um": float(np.sqrt(np.mean(e ** 2)) * 1e6), "train_rmse_um": float(fit_rmse * 1e6)})
    return {"test_rmse_um": float(np.sqrt(err2 / n) * 1e6), "outputs": report,
            "modes_hz": [round(f) for f, _ in (frf_set if modes == "frf" else found)]}


def measure_per_amplitude(level: int = 100, peaks: int = 20, order: int = 2, single: bool = False) -> float:
    """Test RMSE [um] over the three outputs of a model trained at the test's own amplitude (as the
    benchmark's linear models per amplitude are): leave one realisation out, trained on the others,
    each in turn. Poles: the ``peaks`` largest peaks of the 300 mV set's frequency response."""
    u, y = load(level)
    steady = np.arange(2 * PERIOD) >= PERIOD
    poles = sum((cc.mode_poles(f, z, T) for f, z in frf_modes(peaks)), [])
    tot, n = 0.0, 0
    for k in range(3):
        idx = order_drives(k)[:1] if single else order_drives(k)
        A = [cc.columns(u[r][:, idx], T, [order] * len(idx), poles)[0][steady] for r in range(u.shape[0])]
        for test in range(u.shape[0]):
            tr = [r for r in range(u.shape[0]) if r != test]
            c, _ = cc._lstsq(np.concatenate([A[r] for r in tr]), np.concatenate([y[r, steady, k] for r in tr]))
            e = A[test] @ c - y[test, steady, k]
            tot += float(e @ e)
            n += len(e)
    return float(np.sqrt(tot / n) * 1e6)


def _fit_stacked(ur, yr, poles, mask, max_order, orders=None):
    """cc.fit on the realisations stacked, each realisation's columns started at rest: the orders by
    BIC over every fitted sample, the basis built per realisation (not across the joins)."""
    R, N, m = ur.shape
    # the fit builds its columns from the drives given; to restart the filters per realisation the
    # realisations are separated by N samples of zero drive (the filters then start at rest again,
    # to the decay of the basis over N samples: |pole|^N ~ 1e-20 here) and those samples not fitted
    gap = np.zeros((N, m))
    d = np.concatenate([np.concatenate([ur[r], gap]) for r in range(R)])
    y = np.concatenate([np.concatenate([yr[r], np.zeros(N)]) for r in range(R)])
    fm = np.concatenate([np.concatenate([mask[r * N:(r + 1) * N], np.zeros(N, bool)]) for r in range(R)])
    return cc.fit(y, d, T, poles, names=("u", "u_2", "u_3")[:m], max_order=max_order, fit_mask=fm,
                  orders=orders)


def diagnose_records(levels=(100, 300), outputs=(1,), realisations=(1,)) -> list[dict]:
    """``piezorun diagnose`` (the library call) on records of output k with all three drives: the residual
    before / after [um] on the record's validation blocks, the effects and paths chosen, thread CPU [s]."""
    import tempfile
    import time

    from piezorun.analysis.diagnose import diagnose
    from piezorun.analysis.measured import read_run

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for level in levels:
            for k in outputs:
                paths = records(Path(tmp) / f"{level}_{k}", level, k - 1)
                for r in realisations:
                    t0 = time.thread_time()
                    d = diagnose(read_run(paths[r - 1]))
                    cpu = time.thread_time() - t0
                    cc_eff = [e for e in d.effects if e.effect == "cross_coupling"]
                    rows.append({"level_mV": level, "output": k, "realisation": r, "verdict": d.verdict,
                                 "before_um": d.residual_rms_before * 1e6, "after_um": d.residual_rms_after * 1e6,
                                 "noise_nm": d.noise_rms * 1e9, "cpu_s": cpu,
                                 "paths": [(p.drive, p.order, len(p.poles)) for p in cc_eff[0].params.paths]
                                 if cc_eff else []})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("records")
    r.add_argument("out", type=Path)
    r.add_argument("--level", type=int, choices=(100, 300), default=100)
    r.add_argument("--output", type=int, choices=(1, 2, 3), default=1)
    m = sub.add_parser("measure")
    m.add_argument("--max-order", type=int, default=10)
    m.add_argument("--modes", choices=("main", "all", "frf"), default="main")
    m.add_argument("--orders", type=int, default=None, help="basis repetitions of every drive (default: BIC)")
    m.add_argument("--peaks", type=int, default=10, help="--modes frf: how many peaks")
    m.add_argument("--both", action="store_true", help="also the own drive alone")
    m.add_argument("--per-amplitude", action="store_true",
                   help="train and test at 100 mV, leaving one realisation out (as the published models per amplitude)")
    g = sub.add_parser("diagnose", help="diagnose records (all three drives) and print the residual and CPU time")
    g.add_argument("--level", type=int, choices=(100, 300), action="append")
    g.add_argument("--output", type=int, choices=(1, 2, 3), action="append")
    g.add_argument("--realisation", type=int, action="append")
    a = ap.parse_args(argv)
    if a.cmd == "diagnose":
        print("| level [mV] | output | realisation | verdict | before [um] | after [um] | noise [nm] | paths (drive, "
              "order, poles) | CPU [s] |\n|---|---|---|---|---|---|---|---|---|")
        for w in diagnose_records(a.level or [100, 300], a.output or [1], a.realisation or [1]):
            print(f"| {w['level_mV']} | {w['output']} | {w['realisation']} | {w['verdict']} | {w['before_um']:.3f} | "
                  f"{w['after_um']:.3f} | {w['noise_nm']:.2f} | {w['paths']} | {w['cpu_s']:.1f} |", flush=True)
        return 0
    if a.cmd == "records":
        for p in records(a.out, a.level, a.output - 1):
            print(p)
        return 0
    if a.per_amplitude:
        for single in ((True, False) if a.both else (False,)):
            what = "own drive only (u)" if single else "all three drives (u, u_2, u_3)"
            rmse = measure_per_amplitude(100, a.peaks, a.orders or 2, single)
            print(f"{what}, 100 mV, leave one realisation out, {a.peaks} FRF modes, order {a.orders or 2}: "
                  f"test RMSE {rmse:.4f} um (published linear MIMO {PUBLISHED[100]} um)")
        return 0
    for single in ((True, False) if a.both else (False,)):
        res = measure(a.max_order, single, a.modes, a.orders, a.peaks)
        what = "own drive only (u)" if single else "all three drives (u, u_2, u_3)"
        how = f"orders by BIC up to {a.max_order}" if a.orders is None else f"order {a.orders}"
        print(f"{what}, basis on the {a.modes} mode(s) {res['modes_hz']} Hz, {how}: test RMSE {res['test_rmse_um']:.4f} um at 100 mV (published linear MIMO "
              f"{PUBLISHED[100]} um)")
        for o in res["outputs"]:
            print(f"  y{o['output']}: mode {o['mode_hz']:.1f} Hz, zeta {o['zeta']:.3f}, orders {o['orders']}, "
                  f"test {o['test_rmse_um']:.4f} um, train {o['train_rmse_um']:.4f} um")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
