"""The paper's three-step model-free PI-Lead tuning (Section 3), the Ziegler-Nichols
ultimate-sensitivity baseline, and the comparison of Section 4.

Every decision is made from the measured output alone, through
:class:`~pilead_fmi.session.Session`: "run this experiment, give me its reading". One module
per part of the procedure, in its order:

=============  ==========================================================================
settings       :class:`TuningSettings`, the procedure's settings and their checks
results        what the procedure found (:class:`TuningResult` and its parts)
runs           one experiment, lengthened to the oscillation it expects
ultimate       the search for an ultimate point, shared by step 1 and Ziegler-Nichols
loop_gain      Section 2's loop gain k
steps          steps 1-3: Ti, Kp, the Lead
prediction     a controller's loop predicted from another's measured loop, model-free
guards         the PI with room and the Lead guarded, from the PI's measured loop
baseline       the Ziegler-Nichols PID and the comparison of Section 4
margins        the robustness of every final loop
verdicts       a verdict on every controller, and the one recommended
procedure      ``tune``: the parts in order, and the checks before a run
=============  ==========================================================================
"""

from .baseline import compare, ziegler_nichols
from .loop_gain import loop_gain
from .margins import loop_robustness, robustness
from .procedure import check, pilead, tune, zn_only
from .results import PARTS, GainScan, LoopGain, Robustness, TuningResult, Ultimate
from .settings import MAX_TI, TuningSettings
from .steps import gain, integrator_time, lead
from .ultimate import ultimate_search

__all__ = ["MAX_TI", "PARTS", "GainScan", "LoopGain", "Robustness", "TuningResult",
           "TuningSettings", "Ultimate", "check", "compare", "gain", "integrator_time", "lead",
           "loop_gain", "loop_robustness", "pilead", "robustness", "tune", "ultimate_search",
           "ziegler_nichols", "zn_only"]

# doctest.testmod(pilead_fmi.tuning) finds only what this module defines: name the examples.
__test__ = {"TuningSettings": TuningSettings}
