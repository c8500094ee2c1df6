"""Experiment design: the Cramer-Rao bound of a recording plan's scale and gravity (docs/planning.md).

Modules, in dependency order (the rig's right-hand side on many samples is
:func:`springgraph.physics.rhs.make_rhs_batch`): :mod:`.tangent` (tangent-linear RK4 steps), :mod:`.plan` (:class:`RecordingPlan`, its base
motion and linearised recording), :mod:`.sensitivity` (VO pose sensitivities and their Fisher
information), :mod:`.bound` (priors, Schur complement, :class:`PlanBound`, what-if table).
"""

from springgraph.planning.bound import PlanBound, plan_bound
from springgraph.planning.plan import BaseKind, RecordingPlan
from springgraph.planning.whatif import WhatIf, what_if

__all__ = ["BaseKind", "RecordingPlan", "PlanBound", "plan_bound", "WhatIf", "what_if"]
