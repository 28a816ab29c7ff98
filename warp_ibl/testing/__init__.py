"""Helpers for the tests, chi-square checks and benchmarks; the renderer and the viewer never import them.

- ``envmap_batch``, ``bsdf_batch``, ``texture_batch``: the library's ``@wp.func``s launched over NumPy
  batches (one kernel per helper, NumPy in, NumPy out).
- ``chi2``: chi-square goodness-of-fit of sampled directions against their pdf.
- ``queries``: batch ray queries for the geometry tests.
- ``mitsuba_scene``: the Mitsuba converter the error benchmark compares against.
"""
