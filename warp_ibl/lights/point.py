"""Point lights (a UsdLux SphereLight with ``treatAsPoint``, or of radius 0): a delta light of intensity I
at ``center``. Its contribution to a point at distance d is I / d^2 per unit of f cos, the far-field
irradiance of the sphere it stands for (I = pi r^2 L; see ``lights.records``)."""

import warp as wp

from .light import LightSample, no_light
from .records import LightRecord


@wp.func
def point_sample(rec: LightRecord, p: wp.vec3) -> LightSample:
    w = rec.center - p
    d2 = wp.dot(w, w)
    if d2 <= 0.0:
        return no_light()
    d = wp.sqrt(d2)
    s = LightSample()
    s.direction = w / d
    s.radiance = rec.radiance / d2
    s.pdf = 1.0
    s.distance = d
    s.delta = 1
    s.light = -1
    return s
