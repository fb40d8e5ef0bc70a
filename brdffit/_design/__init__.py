"""Experimental design: which direction pairs to measure, adaptive acquisition, when to stop.

Fisher information of the model's Jacobian under the instrument's noise model
(:mod:`.fisher`), the reachable candidate pairs (:mod:`.candidates`), greedy selection and
Fedorov exchange (:mod:`.greedy`), the visiting order (:mod:`.tour`), the public
:func:`design` (:mod:`.plan`), plan files (:mod:`.plan_file`) and the adaptive loop
(:mod:`.acquire`). The formulas: docs/physics.md, "Experimental design".
"""

from .acquire import AcquisitionResult, Device, Round, SimulatedDevice, Stop, acquire
from .plan import DesignedPlan, design, fisher_information, predict_stderr
from .plan_file import COLUMNS as PLAN_COLUMNS
from .plan_file import read_plan, write_plan
from .prior import Prior, make_prior

__all__ = [
    "PLAN_COLUMNS",
    "AcquisitionResult",
    "DesignedPlan",
    "Device",
    "Prior",
    "Round",
    "SimulatedDevice",
    "Stop",
    "acquire",
    "design",
    "fisher_information",
    "make_prior",
    "predict_stderr",
    "read_plan",
    "write_plan",
]
