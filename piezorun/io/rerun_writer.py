"""Rerun (.rrd) recording of a scenario: columnar, every varying signal a series of one entity.

Every signal of the table is recorded, in viewer units (signals.DISPLAY: positions and errors
in nm, charge in µC, current in mA; series named in words with the symbol and unit, "stage
position (x1) [nm]"; the units and SI factors also in the entity's static ``units``/``si_factors``
property). The signals that vary are the series of ``/signals``, sent with ``send_columns`` on one
int64-nanosecond ``time`` column; the parameter convergence (each estimate's relative error
against its true value [%]) on ``/convergence``, every 10th row. A signal constant over the whole
run (true parameter values, zeros of absent effects, states of a controller the scenario does not
use) is logged once, as static data on its own entity ``<subsystem>/<quantity>/<name>``.

Determinism: the same config and seed give the same recording id and the same chunks with the
same data, but not the same bytes (Rerun gives every chunk and row a random id, and the
encoder's chunk order can differ): ``rerun rrd compare --unordered`` of two such files passes,
a byte comparison does not (tested).
"""

from __future__ import annotations

import sys
import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from . import signals as sig
from .atomic import atomic_path

APP_ID = "piezorun"
# tab10: series of one entity get distinct colours (x_effect no longer takes x1's)
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
# the parameters whose relative error the convergence view shows (q0 is an offset of integrated
# current, near 0 and not a model parameter; beta_iss follows from b0bar)
CONVERGENCE_PARAMS = ("alpha", "beta", "gamma", "kq", "b0bar")
# entities drawn in a colour of their own, so they differ from what shares their view
COLOURS = {"/reference/position": ((200, 200, 200), (150, 150, 150))}
LOOP = "/loop"
ROWS_PER_SEND = 1 << 16   # write_diagnosis: rows per send_columns call (flushed each when more)
# the Fig. 3 loop is drawn in a box of LOOP_W x LOOP_H scene units (the 2-D view keeps the aspect:
# voltage and charge are scaled into it, the axes' ticks give their values)
LOOP_W, LOOP_H = 100.0, 62.0
LOOP_POINTS = 1500   # points per curve of the Fig. 3 loop in the viewer
LOOP_BOUNDS = (-17.0, LOOP_W + 4.0, -6.0, LOOP_H + 14.0)   # x_min, x_max, y_min, y_max


def recording_id(config_hash: str, scenario: str) -> str:
    """Deterministic id: the same config and scenario give the same recording id."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"piezorun/{config_hash}/{scenario}"))


# every signal that varies over the run is one series of this entity: one row id and one time column
# per row for all of them (an entity per quantity repeated both ~40 times, 13.8 against 6.8 bytes per
# value); the views below pick their series from it (SeriesLines.visible_series, per view)
SIGNALS = "/signals"
# each estimate's relative error against its true value [%], every CONVERGENCE_EVERY-th row: a view of
# the estimates' convergence over seconds needs no 50 kHz (at every row these derived series made the
# .rrd 3-5 % larger than the .mcap, which does not hold them)
CONVERGENCE = "/convergence"
CONVERGENCE_EVERY = 10
# the default views: (name, signals shown); "%" shows the convergence series (estimate vs true value)
VIEWS = (
    ("reference (yr, grey) and stage position (x1, blue) [nm]", ("yr", "x1")),
    ("tracking error (error = x1 - yr) [nm]", ("error",)),
    ("control signal (u, blue) and compensated command (u_star, orange) [V]", ("u", "u_star")),
    ("parameter convergence: estimate vs true value [%]", ("%",)),
)
CONVERGENCE_VIEW = 3   # its y range keeps the start: the estimates' fall from their initial error is its story
HEADROOM = 0.45        # share of the data's span added above it (the convergence legend sits there)


def blueprint(visible: list[list[bool]] | None = None, ranges: list[tuple[float, float] | None] | None = None
              ) -> rrb.Blueprint:
    """Reference vs position, error, control, parameter convergence [%], and the Fig. 3 loop.

    ``visible``: per time-series view, which series of SIGNALS it shows; ``ranges``: its y range
    (None: the viewer's automatic range; the writer sets them at close from the data after the
    warm-up, with headroom for the legend)."""
    x0, x1, y0, y1 = LOOP_BOUNDS
    views = []
    for k, (name, _) in enumerate(VIEWS):
        kw: dict = {}
        if visible is not None and "%" not in VIEWS[k][1]:
            kw["overrides"] = {SIGNALS: rr.SeriesLines.from_fields(visible_series=visible[k])}
        if ranges is not None and ranges[k] is not None:
            kw["axis_y"] = rrb.ScalarAxis(range=ranges[k], zoom_lock=False)
        origin = CONVERGENCE if "%" in VIEWS[k][1] else SIGNALS
        # the one entity's legend would list all its series (the hidden ones greyed) over the data: the
        # views of SIGNALS name their series and colours in the title instead
        views.append(rrb.TimeSeriesView(name=name, origin=origin, plot_legend=rrb.PlotLegend(
            corner=rrb.Corner2D.RightTop, visible=origin == CONVERGENCE), **kw))
    return rrb.Blueprint(
        rrb.Horizontal(
            # heights for the y labels: the viewer labels ticks only at decade steps ~25 px apart or more
            # (a steady +-6 nm error or a 1300 nm scan in a third of the window showed a single label)
            rrb.Vertical(*views[:3], row_shares=[1.3, 1.4, 0.8]),
            rrb.Vertical(
                views[3],
                rrb.Spatial2DView(name="Fig. 3: actuator voltage vs charge", origin=LOOP,
                                  visual_bounds=rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])),
            ),
        ),
        collapse_panels=True,
    )


class _NoPandas:
    """A module finder that refuses ``pandas`` (ImportError), for :func:`arrow_without_pandas`."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"{name} hidden from pyarrow's first check", name=name)
        return None


def arrow_without_pandas() -> None:
    """Let pyarrow make its checks for pandas with pandas hidden, if pandas is not imported yet: for a
    process that hands pyarrow no pandas object (``piezorun run``, which writes its tables without pandas).

    The SDK turns every value into a pyarrow array, and pyarrow's first conversions import pandas to
    recognise pandas objects (~0.6 s of CPU and ~40 MB on the thread that opens the first recording,
    for a run that hands it only numpy arrays and strings). With pandas hidden (a finder first in
    ``sys.meta_path`` that raises ImportError) those checks answer "no pandas", once each. The price,
    for the rest of the process: pyarrow then takes a pandas object it is given as a plain sequence
    until one of its pandas conversions (``to_pandas``; ``Table.from_pandas`` from its second call)
    imports pandas for it; a categorical column of the first ``Table.from_pandas`` comes out as strings
    (tests/test_rerun_pandas.py). Not for a library process: the ``run`` command calls it."""
    if "pandas" in sys.modules:
        return
    import pyarrow as pa

    sys.meta_path.insert(0, _NoPandas)
    try:
        # the two places that look for pandas, once each: the numpy path's (Cython) and the Python
        # sequences' (C++: the SDK's names, properties and scalars)
        pa.array(np.zeros(1))
        pa.array([0.0])
    finally:
        sys.meta_path.remove(_NoPandas)


def _label(j: int) -> tuple[str, float]:
    """Series name in words with the symbol and viewer unit, and the factor from SI, of table column j."""
    s = sig.SPECS[j]
    unit, f = sig.display(s.unit)
    return sig.label(s.name, unit), f


def _same(col: np.ndarray, v: float) -> bool:
    return bool(np.all(np.isnan(col))) if np.isnan(v) else bool(np.all(col == v))


class RerunWriter:
    """Streams chunks of the signal table (SI) into an .rrd file at ``path``.

    Rows are sent in batches of at least ``BATCH``: each send_columns call has a fixed cost, which
    at the run's 0.1 s chunks outweighed the data. The first batch decides which signals are
    constant (candidates for static data); the others are the series of one entity (SIGNALS) on
    one time column, the estimates' convergence on CONVERGENCE. A candidate that changes later is
    sent from the start on its own entity. ``close`` sends the rest and the blueprint with y ranges
    from the data after ``settle_s`` [s] (the warm-up: its start transient would set the range).
    """

    BATCH = 25_000   # rows

    def __init__(self, path, *, config_hash: str, scenario: str, properties: dict, settle_s: float = 0.0):
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id(config_hash, scenario), send_properties=False)
        # the blueprint is sent at close, with the views' series and y ranges from the data (the viewer
        # keeps the first blueprint a file holds): a file cut short opens in the viewer's own layout
        self.rec.save(str(path))
        if properties:
            self.rec.send_property("run", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))
        self.settle_s = float(settle_s)
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._n_pending = 0
        self._sent_t: list[np.ndarray] = []          # times sent so far (a late-changing constant's past)
        self._cols: np.ndarray | None = None         # table columns of SIGNALS' series, then the convergence
        self._factors: np.ndarray | None = None
        self._solo: list[tuple[str, int, float]] = []                           # entity, column, factor
        self._held: dict[int, tuple[str, float, str, tuple]] = {}   # column -> entity, value, name, colour
        self._conv: tuple[np.ndarray, np.ndarray] | None = None    # estimate and true-value columns
        self._visible: list[list[bool]] = []           # per view: which of SIGNALS' series it shows
        self.names: list[str] = []
        self.conv_names: list[str] = []
        self._rows = 0   # rows sent so far (the convergence's decimation is by row index)
        self._lim = np.full((len(VIEWS), 2, 2), np.nan)   # view, (settled, whole run), (min, max)

    def write(self, t: np.ndarray, tab: np.ndarray) -> None:
        if len(t) == 0:
            return
        self._pending.append((t, tab))
        self._n_pending += len(t)
        if self._n_pending >= self.BATCH:
            self._send()

    def _layout(self, tab: np.ndarray) -> None:
        """SIGNALS' series from the first batch: constant columns held back, the rest in table order."""
        cols, names, colours, factors = [], [], [], []
        for entity, idx in sig.entities().items():
            palette = COLOURS.get(entity, PALETTE)
            for k, j in enumerate(idx):
                name, f = _label(j)
                colour = palette[k % len(palette)]
                if _same(tab[:, j], tab[0, j]):
                    self._held[j] = (f"{entity}/{sig.SPECS[j].name}", float(tab[0, j]), name, colour)
                else:
                    cols.append(j)
                    names.append(name)
                    colours.append(colour)
                    factors.append(f)
        est, true, conv_names = [], [], []
        for e, par in sig.ESTIMATES.items():
            if par not in CONVERGENCE_PARAMS:
                continue
            j_true = sig.NAMES.index(f"{par}_true")
            v = tab[0, j_true]
            if np.isfinite(v) and v != 0.0:
                est.append(sig.NAMES.index(e))
                true.append(j_true)
                conv_names.append(f"{sig.WORDS[e].removesuffix(' estimate')} ({par}) [%]")
        self._cols, self._factors = np.array(cols, dtype=int), np.array(factors)
        self.names = names   # SIGNALS' series names, in column order
        if est:
            self._conv = (np.array(est), np.array(true))
            self.conv_names = conv_names
            self.rec.log(CONVERGENCE, rr.SeriesLines(names=conv_names, colors=[PALETTE[k % len(PALETTE)]
                                                                               for k in range(len(est))]), static=True)
            self.rec.log(CONVERGENCE, rr.AnyValues(unit="%", every=CONVERGENCE_EVERY), static=True)
        for _, shown in VIEWS:
            self._visible.append([sig.SPECS[j].name in shown for j in cols])
        if cols:
            self.rec.log(SIGNALS, rr.SeriesLines(names=names, colors=colours), static=True)
            self.rec.log(SIGNALS, rr.AnyValues(units=[n.rpartition(" [")[2][:-1] for n in names],
                                               si_factors=factors), static=True)

    def _declare(self, entity: str, names: list[str], colors: list, si_unit: str) -> None:
        unit, factor = sig.display(si_unit)
        self.rec.log(entity, rr.SeriesLines(names=names, colors=colors), static=True)
        self.rec.log(entity, rr.AnyValues(unit=unit, si_factor=factor), static=True)

    def _send(self) -> None:
        if not self._pending:
            return
        # the previous batch to the file before this one is sent: the SDK queues what it was sent without
        # bound (a 10 s scenario's batches, ~200 MB, waited in memory for its encoder), and waiting here,
        # not right after sending, lets the encoder work while this thread gathers the next batch
        self.rec.flush()
        t = np.concatenate([p[0] for p in self._pending])
        tab = np.concatenate([p[1] for p in self._pending])
        self._pending.clear()
        self._n_pending = 0
        if self._cols is None:
            self._layout(tab)
        index = [rr.TimeColumn("time", duration=sig.time_ns(t).astype("timedelta64[ns]"))]
        for j in [j for j, (_, v, _, _) in self._held.items() if not _same(tab[:, j], v)]:
            entity, v, name, colour = self._held.pop(j)
            self._declare(entity, [name], [colour], sig.SPECS[j].unit)
            if self._sent_t:   # its past: the constant it held
                past = np.concatenate(self._sent_t)
                self.rec.send_columns(entity, indexes=[rr.TimeColumn(
                    "time", duration=sig.time_ns(past).astype("timedelta64[ns]"))],
                    columns=rr.Scalars.columns(scalars=np.full(len(past), v * sig.display(sig.SPECS[j].unit)[1])))
            self._solo.append((entity, j, sig.display(sig.SPECS[j].unit)[1]))
        values = tab[:, self._cols] * self._factors
        if len(self._cols):
            self.rec.send_columns(SIGNALS, indexes=index, columns=rr.Scalars.columns(scalars=values))
        conv = None
        if self._conv is not None:
            est, true = self._conv
            rows = np.nonzero((self._rows + np.arange(len(t))) % CONVERGENCE_EVERY == 0)[0]
            conv = (tab[rows][:, est] / tab[rows][:, true] - 1.0) * 100.0
            if len(rows):
                self.rec.send_columns(CONVERGENCE, indexes=[rr.TimeColumn(
                    "time", duration=sig.time_ns(t[rows]).astype("timedelta64[ns]"))],
                    columns=rr.Scalars.columns(scalars=conv))
        self._rows += len(t)
        for entity, j, factor in self._solo:
            self.rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=tab[:, j] * factor))
        settled = t >= self.settle_s
        for k, vis in enumerate(self._visible):
            shown = conv if k == CONVERGENCE_VIEW else values[:, np.array(vis, dtype=bool)]
            if shown is None:
                continue
            for m, rows in enumerate((settled, slice(None)) if k != CONVERGENCE_VIEW else (slice(None),) * 2):
                v = shown[rows]
                v = v[np.isfinite(v)]
                if v.size:
                    lo, hi = self._lim[k, m]
                    self._lim[k, m] = np.fmin(lo, v.min()), np.fmax(hi, v.max())
        if self._held:
            self._sent_t.append(t)

    def ranges(self) -> list[tuple[float, float] | None]:
        """Each time-series view's y range: the data after the warm-up (the convergence view: the whole
        run, with HEADROOM above it for its legend), 5 % beyond; None when the view had no finite data."""
        out = []
        for k in range(len(VIEWS)):
            lo, hi = self._lim[k, 1 if k == CONVERGENCE_VIEW or np.isnan(self._lim[k, 0, 0]) else 0]
            if not np.isfinite(lo):
                out.append(None)
                continue
            span = hi - lo if hi > lo else max(abs(hi), 1.0)
            out.append((float(lo - 0.05 * span), float(hi + (HEADROOM if k == CONVERGENCE_VIEW else 0.05) * span)))
        return out

    def loop(self, u: np.ndarray, q_measured: np.ndarray, q_model: np.ndarray) -> None:
        """The Fig. 3 loop (u [V], charge [C]), measured vs model, as a static 2-D plot of at most
        LOOP_POINTS points per curve (every k-th sample and the turning points at min and max u: a
        period at 50 kHz is 5000 samples for a view some 700 px wide)."""
        n = len(u)
        if n > LOOP_POINTS:
            keep = np.unique(np.r_[np.arange(0, n, -(-n // LOOP_POINTS)), np.argmin(u), np.argmax(u), n - 1])
            u, q_measured, q_model = u[keep], q_measured[keep], q_model[keep]
        plot2d(self.rec, LOOP, [("measured (integrated current)", u, q_measured * 1e6, PALETTE[0], 0.7),
                                ("model (15), identified", u, q_model * 1e6, PALETTE[3], 0.2)],
               x_label="actuator voltage u_act [V]", y_label="charge q [µC]")

    def close(self) -> None:
        """Send what is pending, log the signals that stayed constant once (static), send the
        blueprint with the views' series and y ranges, flush and write the footer."""
        self._send()
        for j, (entity, v, name, colour) in self._held.items():
            self._declare(entity, [name], [colour], sig.SPECS[j].unit)
            self.rec.log(entity, rr.Scalars([v * sig.display(sig.SPECS[j].unit)[1]]), static=True)
        self._held.clear()
        if self._visible:
            self.rec.send_blueprint(blueprint(self._visible, self.ranges()), make_active=True, make_default=True)
        self.rec.flush()
        self.rec.disconnect()


def plot2d(rec: rr.RecordingStream, origin: str, curves, *, x_label: str, y_label: str, log_x: bool = False,
           log_y: bool = False, legend_at: tuple[float, float] = (0.62, 0.72)) -> None:
    """An x-y plot as static 2-D data under ``origin``: frame, grid, tick labels, axis names, legend.

    A 2-D view has no axes of its own and keeps the aspect ratio, so each curve ``(label, x, y,
    colour, width)`` is scaled into a LOOP_W x LOOP_H box (log10 first for a log axis) and the
    ticks give the values; show it in ``rrb.Spatial2DView(origin=origin, visual_bounds=
    rrb.VisualBounds2D(x_range=LOOP_BOUNDS[:2], y_range=LOOP_BOUNDS[2:]))``."""
    def tr(v, log):
        v = np.asarray(v, float)
        return np.log10(np.where(v > 0, v, np.nan)) if log else v

    xs = [tr(c[1], log_x) for c in curves]
    ys = [tr(c[2], log_y) for c in curves]
    lo_x, hi_x = np.nanmin([np.nanmin(x) for x in xs]), np.nanmax([np.nanmax(x) for x in xs])
    lo_y, hi_y = np.nanmin([np.nanmin(y) for y in ys]), np.nanmax([np.nanmax(y) for y in ys])
    tx = _log_ticks(lo_x, hi_x) if log_x else _ticks(lo_x, hi_x)
    ty = _log_ticks(lo_y, hi_y) if log_y else _ticks(lo_y, hi_y)
    x0, x1, y0, y1 = tx[0], tx[-1], ty[0], ty[-1]

    def xy(xx, yy):   # scene coordinates: y grows downwards in a 2-D view
        return np.c_[(xx - x0) / (x1 - x0) * LOOP_W, LOOP_H - (yy - y0) / (y1 - y0) * LOOP_H]

    def label(v, log):
        return f"{10.0 ** v:g}" if log else f"{v:g}"

    grey, dark = (170, 170, 170), (70, 70, 70)
    grid = [xy(np.array([v, v]), np.array([y0, y1])) for v in tx] + \
           [xy(np.array([x0, x1]), np.array([v, v])) for v in ty]
    log = rec.log
    log(f"{origin}/axes/grid", rr.LineStrips2D(grid, colors=[dark], radii=[0.08], draw_order=0.0), static=True)
    frame = xy(np.array([x0, x1, x1, x0, x0]), np.array([y0, y0, y1, y1, y0]))
    log(f"{origin}/axes/frame", rr.LineStrips2D([frame], colors=[grey], radii=[0.18], draw_order=1.0), static=True)
    log(f"{origin}/axes/ticks_x", rr.Points2D(xy(tx, np.full(len(tx), y0)) + [0.0, 3.0], radii=[0.01],
                                               labels=[label(v, log_x) for v in tx], colors=[grey],
                                               show_labels=True), static=True)
    log(f"{origin}/axes/ticks_y", rr.Points2D(xy(np.full(len(ty), x0), ty) - [6.0, 0.0], radii=[0.01],
                                               labels=[label(v, log_y) for v in ty], colors=[grey],
                                               show_labels=True), static=True)
    log(f"{origin}/axes/names", rr.Points2D([[LOOP_W / 2, LOOP_H + 9.0], [-9.0, -4.5]], radii=[0.01],
                                             labels=[x_label, y_label], colors=[(230, 230, 230)],
                                             show_labels=True), static=True)
    for k, ((name, _, _, colour, width), x, y) in enumerate(zip(curves, xs, ys)):
        ok = np.isfinite(x) & np.isfinite(y)
        log(f"{origin}/curve{k}", rr.LineStrips2D([xy(x[ok], y[ok])], colors=[colour], radii=[width],
                                                  draw_order=3.0 + k), static=True)
    lx, ly = legend_at
    log(f"{origin}/legend", rr.Points2D([[lx * LOOP_W, (ly + 0.12 * k) * LOOP_H] for k in range(len(curves))],
                                         radii=[1.2], colors=[c[3] for c in curves], labels=[c[0] for c in curves],
                                         show_labels=True, draw_order=9.0), static=True)


def _log_ticks(lo: float, hi: float) -> np.ndarray:
    """Decades (log10 values) covering [lo, hi], at most about 7 of them."""
    a, b = np.floor(lo), np.ceil(hi)
    if b <= a:
        b = a + 1
    step = max(1.0, np.ceil((b - a) / 7))
    return np.arange(a, b + step / 2, step)


def write_diagnosis(path: str | Path, *, t: np.ndarray, x: np.ndarray, u: np.ndarray, model_nominal: np.ndarray,
                    model_augmented: np.ndarray, effect: str, validation: np.ndarray, frequency: np.ndarray,
                    asd_before: np.ndarray, asd_after: np.ndarray, key: str,
                    properties: dict[str, str] | None = None) -> Path:
    """The diagnosis of a measured run as ``path`` (.rrd), with its blueprint: measured vs model
    [nm], residual before/after [nm], residual spectrum (log-log) and the x-vs-u loop.

    Plain arrays, SI: ``t`` [s], ``x`` measured displacement [m], ``u`` [V], the nominal and
    augmented model displacements [m], ``validation`` (bool per sample), ``frequency`` [Hz] with
    the residual's amplitude spectral densities before/after [m/sqrt(Hz)]. ``key`` names the
    recording (its id is derived from it). Written atomically (io.atomic), entered in a held run
    folder's manifest."""
    path = Path(path)
    x0, x1, y0, y1 = LOOP_BOUNDS
    bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])
    bp = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(name="measured vs model x [nm]", origin="/", contents=["/measured/x", "/model"]),
                rrb.TimeSeriesView(name="residual model - measured [nm]", origin="/residual"),
                rrb.TimeSeriesView(name="actuator voltage u [V]", origin="/measured/u"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="residual spectrum (validation samples)", origin="/spectrum",
                                  visual_bounds=bounds),
                rrb.Spatial2DView(name="displacement vs voltage", origin="/loop", visual_bounds=bounds),
            ),
        ),
        collapse_panels=True,
    )
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id(key, "diagnosis"), send_properties=False)
        rec.save(str(tmp), default_blueprint=bp)
        rec.send_property("diagnosis", rr.AnyValues(effect=effect, **(properties or {})))
        series = {
            "/measured/x": (["x [nm]"], [PALETTE[0]], lambda a, b: x[a:b, None] * 1e9),
            "/measured/u": (["u [V]"], [PALETTE[1]], lambda a, b: np.asarray(u[a:b], float)[:, None]),
            "/model": (["nominal [nm]", f"augmented: {effect} [nm]"], [PALETTE[3], PALETTE[2]],
                       lambda a, b: np.c_[model_nominal[a:b], model_augmented[a:b]] * 1e9),
            "/residual": (["before (nominal) [nm]", f"after ({effect}) [nm]"], [PALETTE[3], PALETTE[2]],
                          lambda a, b: np.c_[model_nominal[a:b] - x[a:b], model_augmented[a:b] - x[a:b]] * 1e9),
            "/segments": (["validation [-]"], [PALETTE[7]], lambda a, b: np.asarray(validation[a:b], float)[:, None]),
        }
        n = len(x)
        for ent, (names, colours, data) in series.items():
            rec.log(ent, rr.SeriesLines(names=names, colors=colours), static=True)
            # in chunks of rows: a full-rate recording of a long record makes no full-length temporaries
            for a in range(0, n, ROWS_PER_SEND):
                b = min(n, a + ROWS_PER_SEND)
                idx = [rr.TimeColumn("time", duration=sig.time_ns(t[a:b]).astype("timedelta64[ns]"))]
                rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=data(a, b)))
                if n > ROWS_PER_SEND:
                    rec.flush()      # to the file now: the SDK would otherwise buffer them all
        f = np.asarray(frequency, float)
        keep = f > 0
        plot2d(rec, "/spectrum", [("before (nominal)", f[keep], np.asarray(asd_before)[keep] * 1e9, PALETTE[3], 0.3),
                                  (f"after ({effect})", f[keep], np.asarray(asd_after)[keep] * 1e9, PALETTE[2], 0.3)],
               x_label="frequency f [Hz]", y_label="residual ASD [nm/sqrt(Hz)]", log_x=True, log_y=True,
               legend_at=(0.55, 0.08))
        step = max(1, len(u) // 20000)
        plot2d(rec, "/loop", [("measured", u[::step], x[::step] * 1e9, PALETTE[0], 0.3),
                              (f"model ({effect})", u[::step], model_augmented[::step] * 1e9, PALETTE[3], 0.15)],
               x_label="actuator voltage u [V]", y_label="displacement x [nm]", legend_at=(0.55, 0.72))
        rec.flush()
        rec.disconnect()
    return path


def _ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About ``n`` round tick values (1, 2, 5 x 10^k steps) covering [lo, hi]."""
    if not hi > lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * min((m for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw), default=10.0)
    start, stop = np.floor(lo / step) * step, np.ceil(hi / step) * step
    return np.round(np.arange(start, stop + step / 2, step), 12)
