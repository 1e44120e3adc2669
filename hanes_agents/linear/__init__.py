"""Linear-algebra foundations: LTI discretisation and stabilisability, the graph's matrices.

Pure numpy/scipy functions.  May import: nothing of HANES.
"""

from hanes_agents.linear.graph import (
    effective_adjacency,
    local_error_matrix,
    random_spanning_graph,
    unreachable_from_reference,
)
from hanes_agents.linear.lti import uncontrollable_unstable_modes, zoh

__all__ = [
    "effective_adjacency",
    "local_error_matrix",
    "random_spanning_graph",
    "uncontrollable_unstable_modes",
    "unreachable_from_reference",
    "zoh",
]
