"""Spring models: the protocol, the rig's exact analytic model and the shared operations."""

from springgraph.models.exact import ExactSpringModel
from springgraph.models.operations import (
    elastic_forward,
    equilibrium_deflection,
    invert_model,
    model_forward,
    model_jacobian,
    nominal_deflection,
    uses_rate,
)
from springgraph.models.protocol import SpringModel

__all__ = ["SpringModel", "ExactSpringModel", "uses_rate", "model_forward", "elastic_forward", "nominal_deflection",
           "model_jacobian", "invert_model", "equilibrium_deflection"]
