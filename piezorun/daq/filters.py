"""Analog anti-aliasing and reconstruction filters: Butterworth low-passes of piezorun/lti.py.

Everything here moved to piezorun/lti.py (one LTI module for plant, DAQ and board); the names are
re-exported so that code importing them from this path keeps working until it imports lti itself.
"""

from __future__ import annotations

from ..lti import (ContinuousLTI, DiscreteLTI, butterworth, discretize, first_order, lti_layout,  # noqa: F401
                   lti_output, lti_simulate, lti_state, lti_step, pack_lti, pack_sampled, sampled_add,
                   sampled_begin, sampled_end, sampled_hold_advance, sampled_layout, sampled_node_output,
                   sampled_output, sampled_state, series)
