"""The rig's physics: a 6-DoF Newton-Euler camera on a flexible spring (docs/physics.md).

Modules, in dependency order: :mod:`.params` (effects and the resolved
:class:`Physics`), :mod:`.dynamics` (spring wrench, batched accelerations),
:mod:`.modes` (equilibrium, linearisation, modes, energy of a :class:`Physics`),
:mod:`.effects` (:func:`resolve_effects`: a rig with effects to :class:`Physics`),
:mod:`.analysis` (the same for a :class:`~springgraph.rig.Rig` with effects),
:mod:`.rhs` (the integrator's state and scalar right-hand side). Integration and
recordings: :mod:`springgraph.simulator`.
"""

from springgraph.physics.analysis import camera_accelerations, rig_energy, rig_modes, static_equilibrium
from springgraph.physics.dynamics import com_accelerations, offset_kinematics, spring_wrench
from springgraph.physics.effects import as_physics, resolve_effects
from springgraph.physics.modes import auto_substeps
from springgraph.physics.params import COULOMB_RATE_SCALE, EFFECTS, Effect, Physics
from springgraph.physics.rhs import equilibrium_state, state_from_pose

__all__ = [
    "COULOMB_RATE_SCALE", "Effect", "EFFECTS", "Physics", "resolve_effects", "as_physics",
    "spring_wrench", "com_accelerations", "offset_kinematics", "camera_accelerations",
    "static_equilibrium", "rig_modes", "rig_energy", "auto_substeps", "equilibrium_state", "state_from_pose",
]
