"""safety_filter: keep any commanded (u_r, r) in the viable controls of a constrained system.

The filter's logic (:mod:`.qp`, :mod:`.filters`) knows nothing marine; a constraint model
(:mod:`.model`) supplies the rows, the marine vehicle being one implementation. Gymnasium wrappers
(:mod:`.wrappers`) put a filter between a policy and ``ViableMarine-v0`` or its native vector env.
"""

from .filters import QPSafetyFilter, SwitchingFilter
from .qp import FilterStatus
from .model import ConstraintModel, MarineConstraintModel, Rows
from .wrappers import SafetyFilterWrapper, VectorSafetyFilterWrapper
from .registry import FILTERS, make_filter, wrap_with_filter

__all__ = ["QPSafetyFilter", "SwitchingFilter", "SafetyFilterWrapper", "VectorSafetyFilterWrapper",
           "ConstraintModel", "MarineConstraintModel", "Rows", "FilterStatus", "FILTERS", "make_filter",
           "wrap_with_filter"]
