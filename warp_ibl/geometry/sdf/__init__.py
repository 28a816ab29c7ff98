"""Signed-distance (SDF/CSG) solids: exact fields, generated Warp code per topology, robust sphere tracing.

Integrator API: ``make_sdf_geometry(solids, device) -> SdfGeometry`` (``.data``, ``.intersect``,
``.occluded``, ``.bounds``, ``.key``). Preview API: ``evaluate_field(solid, points)``, ``solid_bounds(solid)``.
"""

from .codegen import SdfData
from .tracer import SdfGeometry, TraceResult, evaluate_field, evaluate_fields, make_sdf_geometry, solid_bounds

__all__ = [
    "SdfData",
    "SdfGeometry",
    "TraceResult",
    "evaluate_field",
    "evaluate_fields",
    "make_sdf_geometry",
    "solid_bounds",
]
