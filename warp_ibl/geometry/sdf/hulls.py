"""Convex hull fields: for a solid's structure, the field of a convex solid that holds it, when it has one.

An intersection or a subtraction, hard or smooth, is never below its first operand's field (``op_subtraction``
and ``op_intersection`` are ``-smin(-a, .)``, and ``smin`` never exceeds the minimum), nor an intersection below
any operand's; so the solid lies in the set where that operand is negative. Down such a chain of first
operands, a convex primitive (sphere, box with or without rounding, capsule, cylinder, capped cone, half-space:
exact distances of convex sets, which are convex functions; an affine placement keeps them convex) is a
*convex hull field* ``a`` of the solid: ``field >= a`` everywhere.

The tracer uses it for rays that start in a solid's box outside the solid (secondary rays leaving its surface):
along the ray, ``phi(t) = a(o + t d)`` is convex, so ``phi(t) >= phi(0) + t phi'(0)`` and
``phi'(0) >= (phi(0) - phi(-s)) / s``. Where ``phi(0) > 0`` and that backward difference is positive, the ray
never enters the hull, so it cannot cross the solid's surface: no march (``tracer.make_march``). Secondary
rays leaving a grid piece (a rounded box minus a ball) through its box faces took ~7 sphere-tracing steps to
leave its box.

``hull_dispatch(classes)`` generates one function for the scene's classes that have a hull (None when none
has: then the tracer compiles none of this); the others answer ``NO_HULL`` (the test fails, the ray marches).
"""

from __future__ import annotations

import functools

import warp as wp

from .codegen import SdfData, _Gen, node_size, structure_key
from .intervals import _IntervalGen, _pick, closed_form
from .params import XF_NONE

#: Leaves whose exact field is a convex function (convex solids).
CONVEX_LEAVES = ("sphere", "box", "capsule", "cylinder", "cone", "plane")
NO_HULL = -1.0e30  # a class without a hull: "inside it" everywhere, so the leaving test never passes


def has_hull(structure: tuple) -> bool:
    """True when the structure's solid lies in a convex primitive down its chain of first operands (any
    operand of an intersection)."""
    kind, _, kids = structure
    if kind in CONVEX_LEAVES:
        return True
    if kind == "subtraction":
        return has_hull(kids[0])
    if kind == "intersection":
        return any(has_hull(k) for k in kids)
    return False


class _HullGen(_Gen):
    """One ``(data, b, p) -> float`` per (sub)structure: the convex hull field, numbers at params[b:]."""

    def func(self, f, tag: str, inline=None):
        return super().func(f, f"hull_{tag}", inline)

    def _node(self, structure: tuple):
        kind, has_xf, kids = structure
        if has_xf == XF_NONE and kind in ("subtraction", "intersection"):
            rel = 1  # params[b] is the smoothness; the operands follow
            for kid in kids if kind == "intersection" else kids[:1]:
                if has_hull(kid):
                    return self._operand(self.node(kid), rel)
                rel += node_size(kid)
        # transforms (the base class wraps the local hull) and the convex primitives themselves
        return super()._node(structure)

    def _operand(self, g, r: int):
        def operand(data: SdfData, b: int, p: wp.vec3) -> float:
            return g(data, b + r, p)

        return self.func(operand, "operand")


@wp.func
def _none(data: SdfData, b: int, p: wp.vec3) -> float:
    return NO_HULL


def _hull_pick(gen: _HullGen, chosen: list, lo: int, hi: int):
    """Dispatch on the class index over ``chosen`` = [(class, function)] (a balanced tree of comparisons)."""
    if hi - lo == 1:
        c0, g = chosen[lo]

        def one(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
            if c == c0:
                return g(data, b, p)
            return _none(data, b, p)

        return gen.func(one, "class")
    mid = (lo + hi) // 2
    left, right = _hull_pick(gen, chosen, lo, mid), _hull_pick(gen, chosen, mid, hi)
    c_mid = chosen[mid][0]

    def pick(data: SdfData, c: int, b: int, p: wp.vec3) -> float:
        if c < c_mid:
            return left(data, c, b, p)
        return right(data, c, b, p)

    return gen.func(pick, "class")


@functools.cache
def hull_dispatch(classes: tuple):
    """``hull(data, c, b, p) -> float``: the convex hull field of class ``c`` (``NO_HULL`` for a class without
    one), or None when no class of the scene has one."""
    gen = _HullGen(f"warp_ibl_sdf_{structure_key(classes)}")
    chosen = [(i, gen.node(s)) for i, s in enumerate(classes) if has_hull(s)]
    if not chosen:
        return None
    return _hull_pick(gen, chosen, 0, len(chosen))


# ------------------------------------------------------------------------------ cutters a ray starts in

# A hard subtraction's solid has no point strictly inside a cutter (its field there is at least -b > 0), so a
# ray that starts inside a cutter with a closed-form interval (a ball, a sharp box: a ray leaving the wall of a
# spherical hole) cannot cross the surface before that cutter's exit: the march starts there.


def has_cutter(structure: tuple) -> bool:
    """True for a subtraction (at the solid's root) with a cutter that may have a closed-form interval."""
    kind, has_xf, kids = structure
    return kind == "subtraction" and has_xf == XF_NONE and any(closed_form(k) for k in kids[1:])


class _CutGen(_IntervalGen):
    def func(self, f, tag: str, inline=None):
        return super().func(f, f"cut_{tag}", inline)

    def exits(self, kids: tuple):
        """``(data, b, ro, rd, t) -> float``: the largest of t and the exits of the closed-form cutters whose
        interval holds the ray's origin (their numbers at their structure offsets from b)."""
        acc = None
        rel = 1 + node_size(kids[0])
        for kid in kids[1:]:
            if closed_form(kid):
                acc = self._exit_step(acc, self.node(kid), rel)
            rel += node_size(kid)
        return acc

    def _exit_step(self, acc, g, r: int):
        def first(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3, t: float) -> float:
            iv = g(data, b + r, ro, rd)
            if iv.ok == 1 and iv.t0 < 0.0 and iv.t1 > t:
                return iv.t1
            return t

        one = self.func(first, "exit")
        if acc is None:
            return one

        def step(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3, t: float) -> float:
            return one(data, b, ro, rd, acc(data, b, ro, rd, t))

        return self.func(step, "exit")


def _cut_root(exits):
    def root(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> float:
        if data.params[b] > 0.0:  # a smooth subtraction's blend reaches into its cutters
            return 0.0
        return exits(data, b, ro, rd, 0.0)

    return root


@wp.func
def _no_exit(data: SdfData, b: int, ro: wp.vec3, rd: wp.vec3) -> float:
    return 0.0


@functools.cache
def cutter_dispatch(classes: tuple):
    """``exit(data, c, b, ro, rd) -> float``: for a class whose root is a hard subtraction, the ray parameter
    where it leaves the closed-form cutters holding its origin (0: none holds it, or another class); None when
    no class of the scene has such a cutter."""
    gen = _CutGen(f"warp_ibl_sdf_{structure_key(classes)}")
    chosen = [(i, gen.func(_cut_root(gen.exits(s[2])), "root")) for i, s in enumerate(classes) if has_cutter(s)]
    if not chosen:
        return None
    return _pick(gen, chosen, 0, len(chosen), _no_exit)
