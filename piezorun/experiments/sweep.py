"""`piezorun sweep`: grids or random samples of config fields x seeds, one Dask task per case.

A sweep config (TOML) names a base experiment config and the axes (dotted config paths).
Every case is validated against the experiment schema before anything is submitted; an
unknown field stops the sweep at once, an impossible value is recorded as a failed case.
Each case is keyed by a hash of its resolved config, so rerunning a sweep skips the cases
already in ``cases.parquet``; the table is rewritten (atomically) after every finished case,
so an interruption loses at most the cases in flight.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..config import Config, ConfigError, config_hash, from_dict, load

NM = 1e9   # metres -> nanometres, the unit of the tables
RAN = ("ok", "saturated")   # a case's statuses whose numbers count (runner.ScenarioResult.ran)


class RangeSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    start: float | None = Field(None, description="grid: first value")
    stop: float | None = Field(None, description="grid: last value (inclusive)")
    num: int | None = Field(None, ge=1, description="grid: number of values")
    low: float | None = Field(None, description="random: lower bound")
    high: float | None = Field(None, description="random: upper bound")
    log: bool = Field(False, description="space values logarithmically")


class SweepConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    base: str = Field(..., description="experiment config, relative to the sweep file")
    mode: Literal["grid", "random", "zip"] = Field(
        "grid", description="full grid of the axes, random sampling, or zip (the i-th values of every axis together)")
    samples: int = Field(0, ge=0, description="random mode: number of sampled points [-]")
    sample_seed: int = Field(0, ge=0, description="random mode: seed of the sampler [-]")
    seeds: int = Field(1, ge=1, description="noise seeds per point [-] (base seed + 0..seeds-1)")
    scenarios: list[str] = Field(default_factory=lambda: ["ff", "ff_hc", "iss", "iss_hc"])
    record: bool = Field(False, description="write recordings per case (off by default)")
    axes: dict[str, list[Any] | RangeSpec] = Field(default_factory=dict, description="dotted config path -> values")

    @model_validator(mode="after")
    def _mode(self) -> "SweepConfig":
        if self.mode == "random" and self.samples < 1:
            raise ValueError("random mode needs samples >= 1")
        if self.mode == "zip":
            lens = {len(v) if isinstance(v, list) else -1 for v in self.axes.values()}
            if -1 in lens or len(lens) > 1:
                raise ValueError("zip mode needs every axis as a list of the same length")
        return self


class SweepError(ValueError):
    """A sweep that cannot start; one line naming the file and key."""


@dataclass(frozen=True)
class Case:
    key: str
    values: dict[str, Any]   # swept values, plus "seed"
    config_json: str | None  # resolved config, None if invalid
    error: str = ""


def _set(d: dict, path: str, value) -> None:
    cur = d
    parts = path.split(".")
    for p in parts[:-1]:
        cur = cur[p]
    cur[parts[-1]] = value


def _field_exists(path: str) -> bool:
    model: Any = Config
    for p in path.split("."):
        fields = getattr(model, "model_fields", None)
        if fields is None or p not in fields:
            return False
        ann = fields[p].annotation
        args = getattr(ann, "__args__", ())
        sub = next((a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)), None)
        model = sub if sub is not None else None
    return True


def _values(spec, mode: str, rng: np.random.Generator, n: int) -> list:
    if isinstance(spec, list):
        return spec if mode == "grid" else [spec[i] for i in rng.integers(0, len(spec), n)]
    if mode == "grid":
        if spec.start is None or spec.stop is None or spec.num is None:
            raise ValueError("a grid range needs start, stop and num")
        f = np.geomspace if spec.log else np.linspace
        return [float(v) for v in f(spec.start, spec.stop, spec.num)]
    if spec.low is None or spec.high is None:
        raise ValueError("a random range needs low and high")
    if spec.log:
        return [float(v) for v in np.exp(rng.uniform(np.log(spec.low), np.log(spec.high), n))]
    return [float(v) for v in rng.uniform(spec.low, spec.high, n)]


def default_out(path: str | Path) -> Path:
    """A sweep's output folder unless given: results/<file stem>/, prefixed sweep_ unless the stem
    already starts with it (configs/sweep_rate.toml -> results/sweep_rate/)."""
    stem = Path(path).stem
    return Path("results") / (stem if stem.startswith("sweep_") else f"sweep_{stem}")


def load_sweep(path: str | Path, seed: int | None = None,
               scenarios: list[str] | None = None) -> tuple[SweepConfig, Config, list[Case]]:
    """Read a sweep, check every axis against the experiment schema, and expand it into cases.

    ``seed`` replaces the base config's seed (the cases use seed, seed + 1, ...); ``scenarios``
    replaces the sweep file's list."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SweepError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from None
    try:
        sw = SweepConfig.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(str(x) for x in e["loc"])
        raise SweepError(f"{path}: {loc}: {e['msg']}") from None
    if scenarios is not None:
        sw = sw.model_copy(update={"scenarios": list(scenarios)})
    from .scenarios import NAMES

    for s in sw.scenarios:
        if s not in NAMES:
            raise SweepError(f"{path}: scenarios: unknown scenario {s!r} (choose from {', '.join(NAMES)})")
    for ax in sw.axes:
        if ax == "seed" or not _field_exists(ax):
            raise SweepError(f"{path}: axes: unknown config field {ax!r}")
    try:
        base = load((path.parent / sw.base).resolve())
    except ConfigError as exc:
        raise SweepError(f"{path}: base: {exc}") from None
    if seed is not None:
        base = base.model_copy(update={"seed": seed})
    rng = np.random.default_rng(sw.sample_seed)
    names = list(sw.axes)
    try:
        if sw.mode == "grid":
            vals = [_values(sw.axes[a], "grid", rng, 0) for a in names]
            points = list(itertools.product(*vals))
        elif sw.mode == "zip":
            points = list(zip(*(sw.axes[a] for a in names)))
        else:
            vals = [_values(sw.axes[a], "random", rng, sw.samples) for a in names]
            points = list(zip(*vals)) if names else [()] * sw.samples
    except ValueError as exc:
        raise SweepError(f"{path}: axes: {exc}") from None
    cases = []
    base_d = base.model_dump()
    for point in points:
        for s in range(sw.seeds):
            d = copy.deepcopy(base_d)
            values = dict(zip(names, point))
            for a, v in values.items():
                _set(d, a, v)
            d["seed"] = base.seed + s
            values["seed"] = base.seed + s
            try:
                cfg = from_dict(d, str(path))
                cj = cfg.model_dump_json()
                key = hashlib.sha256((config_hash(cfg) + ",".join(sw.scenarios)).encode()).hexdigest()[:16]
                cases.append(Case(key, values, cj))
            except ConfigError as exc:
                key = hashlib.sha256(repr(sorted(values.items())).encode()).hexdigest()[:16]
                cases.append(Case(key, values, None, str(exc)))
    return sw, base, cases


ESTIMATES = ("alpha_hat", "beta_hat", "gamma_hat", "kq_hat", "b0bar_hat")


def run_case(config_json: str, scenarios: list[str]) -> list[dict]:
    """One task: run the scenarios of one case, return its summary rows (no recordings)."""
    from .runner import ERROR_SIGNALS, run_scenario, scenario_errors
    from .scenarios import by_name

    cfg = Config.model_validate_json(config_json)
    rows = []
    errors = None
    for name in scenarios:
        try:
            errors = errors or scenario_errors(cfg)   # the same draw for every scenario of the case
            # RMS and final estimates only
            r = run_scenario(cfg, by_name(name), log_all=False, errors=errors, keep=ERROR_SIGNALS, finals=ESTIMATES)
            row = {"scenario": name, "status": r.status, "error": r.message,
                   "rms_nm": r.rms * NM, "rms_measured_nm": r.rms_measured * NM}
            for p in ESTIMATES:
                row[f"{p}_err_pct"] = (r.final(p) / r.truth[p] - 1) * 100 if r.ran else math.nan
        except Exception as exc:  # noqa: BLE001 - a failed case is recorded, the sweep goes on
            row = {"scenario": name, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                   "rms_nm": math.nan, "rms_measured_nm": math.nan}
        rows.append(row)
    return rows


def _rows_for(case: Case, rows: list[dict]) -> list[dict]:
    return [{"case": case.key, **{f"axis:{k}" if k != "seed" else "seed": v for k, v in case.values.items()}, **r}
            for r in rows]


def _write_parquet(df, path: Path) -> None:
    from ..io.atomic import atomic_path

    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)


def summarize(df, out: Path) -> None:
    """Per scenario and swept values: mean, std, median and 95 % interval of the RMS error [nm] (true
    position), mean and std of the measured one; summary.csv (full precision) and summary.md."""
    import pandas as pd

    from ..io.tables import write_table

    axes = [c for c in df.columns if c.startswith("axis:")]
    df = df.copy()
    for a in axes:   # a table-valued axis (e.g. plant_effect) groups and prints by its text
        if df[a].map(lambda v: isinstance(v, (dict, list, tuple, np.ndarray))).any():
            df[a] = df[a].map(_label)
    rows = []
    for keys, g in df.groupby(["scenario", *axes], sort=True, dropna=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        # sorted: the cases arrive in the order the workers finish them, and a float sum depends on its order
        # a saturated case ran to the end: its numbers count, and the 'saturated' column says how many
        ran = g["status"].isin(RAN)
        ok = np.sort(g[ran]["rms_nm"].to_numpy(dtype=float))
        stats = [np.mean(ok), np.std(ok, ddof=1) if len(ok) > 1 else math.nan, np.median(ok),
                 np.percentile(ok, 2.5), np.percentile(ok, 97.5)] if len(ok) else [math.nan] * 5
        okm = np.sort(g[ran]["rms_measured_nm"].to_numpy(dtype=float))
        mstats = [np.mean(okm), np.std(okm, ddof=1) if len(okm) > 1 else math.nan] if len(okm) else [math.nan] * 2
        rows.append([*(k.item() if hasattr(k, "item") else k for k in keys), len(g), int((~ran).sum()),
                     int((g["status"] == "saturated").sum()), *map(float, stats), *map(float, mstats)])
    cols = ["scenario", *[a[5:] for a in axes], "cases", "failed", "saturated", "rms_mean_nm", "rms_std_nm", "rms_median_nm",
            "rms_p2.5_nm", "rms_p97.5_nm", "rms_measured_mean_nm", "rms_measured_std_nm"]
    table = pd.DataFrame(rows, columns=cols)
    lines = claim_lines(claims_table(table))
    notes = ["the paper's claims per swept point on the mean over seeds of the measured position (claims.md "
             "holds them on the true position too):", *lines] if lines else []
    write_table(table, out / "summary.csv", out / "summary.md",
                title="Sweep: RMS tracking error [nm] per scenario and swept value", notes=notes)
    if lines:
        write_table(claims_table(table), out / "claims.csv", out / "claims.md",
                    title="Sweep: the paper's claims per swept point (mean RMS over seeds)",
                    notes=["'paper': the four scenarios as the paper describes them; 'preview': FF+HC and ISS+HC "
                           "replaced by their *_preview rows (the reference aimed ahead by the latency the loop "
                           "does not anticipate; not in the paper), compared with the same Table 4 rows"])


def _label(v) -> str:
    """Text of a table- or list-valued axis value: 'key=value, ...', lists as [a b]."""
    if isinstance(v, dict):
        return ", ".join(f"{k}={_label(x)}" for k, x in sorted(v.items()) if x is not None)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + " ".join(_label(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) else str(v)


def claims_table(summary) -> "pd.DataFrame":
    """The paper's claims (experiments/table4.claims) per swept point of a sweep summary (one row per
    scenario and point, RMS means in nm): one row per point, claim set (paper, preview), position
    (lab: the interferometer zeroed over the quiet segment; true) and claim. Empty if the sweep lacks the four Table 4 scenarios."""
    import pandas as pd

    from .table4 import claims

    axes = [c for c in summary.columns if c not in _SUMMARY_STATS and c != "scenario"]
    rows = []
    for keys, g in summary.groupby(axes, sort=True, dropna=False) if axes else [((), summary)]:
        keys = keys if isinstance(keys, tuple) else (keys,)
        point = [k.item() if hasattr(k, "item") else k for k in keys]
        for position, col in (("lab", "rms_measured_mean_nm"), ("true", "rms_mean_nm")):
            rms = {n: v / NM for n, v in zip(g["scenario"], g[col])}
            for kind, preview in (("paper", False), ("preview", True)):
                for name, ok, detail in claims(rms, preview):
                    rows.append([*point, kind, position, name, "PASS" if ok else "FAIL", detail])
    return pd.DataFrame(rows, columns=[*axes, "claims", "position", "claim", "result", "detail"])


def claim_lines(table) -> list[str]:
    """One line per swept point, claim set and position (true, lab): 'PASS|FAIL ... (numbers)'."""
    if not len(table):
        return []
    axes = list(table.columns[:list(table.columns).index("claims")])
    out = []
    for keys, g in table.groupby([*axes, "claims", "position"], sort=False, dropna=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        point = ", ".join(f"{a} = {v:g}" if isinstance(v, (int, float)) else f"{a} = {v}" for a, v in zip(axes, keys))
        n_fail = int((g["result"] == "FAIL").sum())
        head = f"{'PASS' if n_fail == 0 else 'FAIL'} [{point}; {keys[-2]}, {keys[-1]}]"
        out.append(head + ": " + "; ".join(f"{r} {c} ({d})" for c, r, d in zip(g["claim"], g["result"], g["detail"])))
    return out


_SUMMARY_STATS = ("cases", "failed", "saturated", "rms_mean_nm", "rms_std_nm", "rms_median_nm", "rms_p2.5_nm", "rms_p97.5_nm",
                  "rms_measured_mean_nm", "rms_measured_std_nm")


SCHEDULER_TIMEOUT = 5.0   # s to reach a --scheduler before giving up


def connect(scheduler: str, timeout: float = SCHEDULER_TIMEOUT):
    """A Dask client of the scheduler at ``scheduler``; SweepError (one line) if it cannot be reached."""
    import socket

    from dask.distributed import Client
    from distributed.comm import parse_address, parse_host_port

    def refuse(why: str) -> SweepError:
        return SweepError(f"--scheduler {scheduler}: no Dask scheduler reachable ({why}; timeout {timeout:g} s)")

    try:
        protocol, loc = parse_address(scheduler)
        if protocol == "tcp":
            # a refused or unresolvable address fails here at once, not after Dask's retries
            socket.create_connection(parse_host_port(loc), timeout=timeout).close()
    except (OSError, ValueError, TypeError) as exc:
        raise refuse(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    try:
        return Client(scheduler, timeout=timeout)
    except (TimeoutError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise refuse(f"no answer as a scheduler: {msg[:200]}") from None
    except Exception:  # noqa: BLE001 - whatever answers there, it is not a scheduler we can use
        # e.g. a web server: its reply read as Dask's length prefix asked for exabytes (MemoryError)
        raise refuse("something answers at that address, but not in Dask's protocol") from None


def run_sweep(
    path: str | Path, out: Path | None = None, scheduler: str | None = None, workers: int = 2,
    progress: Callable[[int, int, int], None] | None = None, seed: int | None = None,
    scenarios: list[str] | None = None,
) -> tuple[Path, int, int]:
    """Run (or resume) a sweep; returns (output folder, cases run now, cases skipped).
    ``seed`` and ``scenarios`` as in :func:`load_sweep`."""
    import pandas as pd
    from dask.distributed import Client, LocalCluster, as_completed

    sw, base, cases = load_sweep(path, seed, scenarios)
    remote = connect(scheduler) if scheduler else None   # refused before anything is written
    out = Path(out or default_out(path))
    out.mkdir(parents=True, exist_ok=True)
    table = out / "cases.parquet"
    df = pd.read_parquet(table) if table.exists() else pd.DataFrame()
    done = set(df["case"]) if len(df) else set()
    todo = [c for c in cases if c.key not in done]
    skipped = len(cases) - len(todo)
    frames = [df] if len(df) else []
    failed = 0

    def record(case, rows):
        nonlocal failed
        failed += any(r["status"] not in RAN for r in rows)
        frames.append(pd.DataFrame(_rows_for(case, rows)))
        _write_parquet(pd.concat(frames, ignore_index=True), table)

    invalid = [c for c in todo if c.config_json is None]
    for c in invalid:
        record(c, [{"scenario": s, "status": "invalid", "error": c.error, "rms_nm": math.nan,
                    "rms_measured_nm": math.nan} for s in sw.scenarios])
    valid = [c for c in todo if c.config_json is not None]
    n_done = len(invalid)
    if progress:
        progress(n_done, len(todo), failed)
    if valid:
        cluster = None
        if remote is not None:
            client = remote
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            futures = {client.submit(run_case, c.config_json, sw.scenarios, key=f"case-{c.key}", pure=False): c
                       for c in valid}
            for fut in as_completed(futures):
                c = futures[fut]
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker lost or killed: record and go on
                    rows = [{"scenario": s, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                             "rms_nm": math.nan, "rms_measured_nm": math.nan} for s in sw.scenarios]
                record(c, rows)
                n_done += 1
                if progress:
                    progress(n_done, len(todo), failed)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elif remote is not None:
        remote.close()
    all_df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if len(all_df):
        summarize(all_df, out)
    return out, len(todo), skipped
