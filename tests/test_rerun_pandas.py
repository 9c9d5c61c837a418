"""io/rerun_writer.arrow_without_pandas (called by `piezorun run`): recording without importing pandas."""

import subprocess
import sys

from .conftest import ROOT

CHILD = r"""
import sys
import numpy as np
from piezorun.io import rerun_writer as rw
from piezorun.io import signals as sig
if sys.argv[2] == "probe":
    rw.arrow_without_pandas()
n = 3000
t = np.arange(n) * 2e-5
tab = np.random.default_rng(1).standard_normal((n, len(sig.SPECS)))
w = rw.RerunWriter(sys.argv[1], config_hash="h", scenario="ff", properties={"seed": 1, "name": "x"})
w.write(t, tab)
w.close()
print("pandas" in sys.modules)
import pandas as pd
import pyarrow as pa
df = pd.DataFrame({"c": pd.Categorical(["a", "b"]), "x": [1.0, None]})
for _ in range(2):
    print(pa.Table.from_pandas(df, preserve_index=False).schema.field("c").type)
"""


def _child(path, mode):
    return subprocess.run([sys.executable, "-c", CHILD, str(path), mode], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=True).stdout.split("\n")


def test_a_recording_after_the_probe_imports_no_pandas(tmp_path):
    """In fresh processes (pytest's has pandas loaded): a Rerun recording imports pandas (pyarrow's
    first conversions, ~0.6 s), after arrow_without_pandas it does not. The price its docstring
    states: pandas imported later, the first Table.from_pandas takes a categorical column as strings,
    the second converts it as pyarrow does without the probe."""
    plain, probed = _child(tmp_path / "a.rrd", "plain"), _child(tmp_path / "b.rrd", "probe")
    assert plain[0] == "True" and probed[0] == "False"
    assert plain[1].startswith("dictionary<") and plain[2] == plain[1]
    assert probed[1] == "string" and probed[2] == plain[1]
    assert (tmp_path / "b.rrd").stat().st_size > 3000 * 8
