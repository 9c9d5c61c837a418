"""Rerun (.rrd) recording of a scenario: columnar, one entity per subsystem quantity.

send_columns with an int64-nanosecond ``time`` column and Scalars.columns; series
names and units logged once, static, with SeriesLines; an explicit recording id and
no automatic properties, so the same run gives the same file content; the run's
metadata as recording properties; a default blueprint saved before any data.
"""

from __future__ import annotations

import uuid

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from . import signals as sig

APP_ID = "piezorun"
UC = 1e6  # C -> uC for the 2-D loop view only (equal-aspect view)


def recording_id(config_hash: str, scenario: str) -> str:
    """Deterministic id: the same config and scenario give the same recording id."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"piezorun/{config_hash}/{scenario}"))


def blueprint() -> rrb.Blueprint:
    """Reference vs position, error, control, parameter convergence, and the Fig. 3 loop."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(name="reference vs position [m]", origin="/",
                                   contents=["/reference/position", "/plant/position"]),
                rrb.TimeSeriesView(name="tracking error [m]", origin="/error"),
                rrb.TimeSeriesView(name="control signal [V]", origin="/control/voltage"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="parameter convergence", origin="/estimates",
                                   contents=["/estimates/alpha", "/estimates/beta", "/estimates/gamma",
                                             "/estimates/kq", "/estimates/b0bar"]),
                rrb.Spatial2DView(name="hysteresis loop: u_act [V] vs charge [uC] (Fig. 3)", origin="/loop"),
            ),
        ),
        collapse_panels=True,
    )


class RerunWriter:
    """Streams chunks of the signal table into an .rrd file at ``path``.

    Rows are sent in batches of at least ``BATCH``: each send_columns call has a fixed cost
    (per entity), which at the run's 0.1 s chunks outweighed the data. ``close`` sends the rest.
    """

    BATCH = 25_000   # rows

    def __init__(self, path, *, config_hash: str, scenario: str, properties: dict):
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id(config_hash, scenario), send_properties=False)
        self.rec.save(str(path), default_blueprint=blueprint())
        self.rec.send_property("run", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))
        for entity, idx in sig.entities().items():
            names = [f"{sig.SPECS[j].name} [{sig.SPECS[j].unit}]" for j in idx]
            self.rec.log(entity, rr.SeriesLines(names=names), static=True)
        self._groups = [(e, np.array(i)) for e, i in sig.entities().items()]
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._n_pending = 0

    def write(self, t: np.ndarray, tab: np.ndarray) -> None:
        if len(t) == 0:
            return
        self._pending.append((t, tab))
        self._n_pending += len(t)
        if self._n_pending >= self.BATCH:
            self._send()

    def _send(self) -> None:
        if not self._pending:
            return
        t = np.concatenate([p[0] for p in self._pending])
        tab = np.concatenate([p[1] for p in self._pending])
        self._pending.clear()
        self._n_pending = 0
        index = [rr.TimeColumn("time", duration=sig.time_ns(t).astype("timedelta64[ns]"))]
        for entity, idx in self._groups:
            self.rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=tab[:, idx]))

    def loop(self, u: np.ndarray, q_measured: np.ndarray, q_model: np.ndarray) -> None:
        """The voltage-charge loop, measured vs model, as static 2-D line strips (charge in uC)."""
        self.rec.log("/loop/measured", rr.LineStrips2D([np.c_[u, -q_measured * UC]], colors=[[31, 119, 180]],
                                                        labels=["measured"]), static=True)
        self.rec.log("/loop/model", rr.LineStrips2D([np.c_[u, -q_model * UC]], colors=[[214, 39, 40]],
                                                     labels=["model (15)"]), static=True)

    def close(self) -> None:
        """Send what is pending, flush and write the footer."""
        self._send()
        self.rec.flush()
        self.rec.disconnect()
