"""Tables and figures: CSV at CSV_DIGITS significant digits, rounded Markdown, reproducible PNG + SVG."""

import math

import matplotlib.pyplot as plt
import pandas as pd

from piezorun.io.figures import save_figure
from piezorun.io.tables import read_csv, write_table


def test_csv_keeps_its_stated_precision_and_markdown_rounds(tmp_path):
    """The CSV keeps CSV_DIGITS (8) significant digits: the digits beyond depend on the CPU (1e-15
    relative between a host and a generic numba build, README "Reproducing the tables")."""
    df = pd.DataFrame({"scenario": ["ff", "iss"], "label": ["a, b", "c"], "rms_nm": [24.51605722084623, math.nan],
                       "seed": [7, 7], "message": [None, "diverged"]})
    write_table(df, tmp_path / "s.csv", tmp_path / "s.md", md_columns={"scenario": "scenario", "rms_nm": "RMS [nm]",
                                                                       "seed": "seed", "message": "message"},
                title="T", notes=["n"])
    back = pd.read_csv(tmp_path / "s.csv")
    assert back["rms_nm"][0] == 24.516057 and math.isnan(back["rms_nm"][1])
    assert "24.516057," in (tmp_path / "s.csv").read_text()
    assert back["label"][0] == "a, b"
    md = (tmp_path / "s.md").read_text()
    assert "| ff | 24.52 | 7 | - |" in md and "| iss | - | 7 | diverged |" in md and md.startswith("# T\n")
    cols, rows = read_csv(tmp_path / "s.csv")
    assert cols[:3] == ["scenario", "label", "rms_nm"] and rows[1]["rms_nm"] == "" and rows[0]["message"] == ""
    assert "nan" not in (tmp_path / "s.csv").read_text().lower()


def test_figures_are_png_at_200_dpi_and_svg_and_reproducible(tmp_path):
    def fig():
        f, ax = plt.subplots(figsize=(2, 1))
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("charge q [µC]")
        return f

    a = save_figure(fig(), tmp_path / "a" / "f.png")
    b = save_figure(fig(), tmp_path / "b" / "f.png")
    assert [p.name for p in a] == ["f.png", "f.svg"]
    for x, y in zip(a, b):
        assert x.read_bytes() == y.read_bytes(), x.name
    from PIL import Image

    with Image.open(a[0]) as im:
        assert im.size == (400, 200)
    assert "µC" in a[1].read_text()
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["f.png", "f.svg"]
