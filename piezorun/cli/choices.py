"""``str`` Enums of the CLI's choices, built from the names the library declares."""

from __future__ import annotations

from enum import Enum
from .. import effects
from ..experiments.scenarios import NAMES

ScenarioName = Enum("ScenarioName", {n: n for n in NAMES}, type=str)
ScenarioName.__doc__ = "A Table 4 scenario (experiments/scenarios.py)."

# the effects a closed-loop truth plant can carry: the config schema's choices
EffectName = Enum("EffectName", {n: n for n in effects.names()}, type=str)
EffectName.__doc__ = "An effect of the closed-loop truth plant (the registry, piezorun/effects/)."


class ExportFormat(str, Enum):
    """Table formats of `piezorun export`."""

    parquet = "parquet"
    csv = "csv"


# what a bad choice is called in the error line, by parameter name
NOUNS = {"scenario": "scenario", "plant_effect": "effect", "to": "format"}
