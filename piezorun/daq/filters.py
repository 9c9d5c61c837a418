"""Analog anti-aliasing and reconstruction filters: Butterworth low-passes of piezorun/lti.py.

The LTI types and kernels live in piezorun/lti.py (one LTI module for plant, DAQ and board). The
names below are re-exported only for the importers not yet switched: control/board.py,
experiments/runner.py, tests/test_board.py and tests/test_plant_effect.py.
"""

from __future__ import annotations

from ..lti import (ContinuousLTI, DiscreteLTI, butterworth, discretize, first_order, lti_layout,  # noqa: F401
                   lti_output, lti_simulate, lti_step, pack_lti, series)
