"""Procedural object families: deterministic, watertight, graspable tabletop shapes.

Each family is a category (box, mug, bottle, ...) whose generator draws its own shape parameters (aspect
ratios, radii, wall thickness, counts) from a seeded RNG, so one family yields many distinct objects.
Solids are built with manifold3d (extrusion, revolution, hulls, booleans), whose output is manifold by
construction; every mesh is still validated with trimesh and regenerated from a fresh sub-seed if it fails.

Conventions of the returned mesh: metres, z up in a natural resting pose, centred on its bounding-box centre,
largest axis-aligned extent == ``size``. Thin parts (walls, handles, arms) are at least ``MIN_THICKNESS``
thick at the requested size (for sizes above ~2 cm), so a physics engine resolves their contacts.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Callable

import manifold3d as mf
import numpy as np
import trimesh

from ugt import UgtError

MIN_THICKNESS = 0.006  # metres: thinnest wall/handle/arm at the requested size
MAX_FACES = 5000  # keeps downstream convex decomposition and point sampling fast
_ATTEMPTS = 12
_SEG = 48  # circular segments of revolved and round parts (smooth enough at 15 cm, ~3 mm chords)

Generator = Callable[[np.random.Generator, float], "tuple[object, dict, float]"]


@dataclass(frozen=True)
class Family:
    name: str
    description: str
    # generator(rng, tmin) -> (solid, params, thin): solid is a manifold3d.Manifold or trimesh.Trimesh in
    # build units (largest extent about 1); tmin is the least thin-part thickness in those units; thin is the
    # thinnest designed feature, checked against MIN_THICKNESS after scaling. Call generate(), not this.
    generator: Generator


# ----------------------------------------------------------------------------------------------- helpers


def _rng(seed: int, family: str, index: int, tag: str) -> np.random.Generator:
    # hashlib, not hash(): Python salts str hashes per process, which would break determinism.
    digest = hashlib.sha256(f"ugt.families/{int(seed)}/{family}/{int(index)}/{tag}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:16], "little"))


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def _ccw(pts) -> np.ndarray:
    p = np.asarray(pts, dtype=np.float64)
    area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    return p if area > 0 else p[::-1].copy()  # FillRule.Positive keeps only counter-clockwise regions


def _cs(*contours) -> mf.CrossSection:
    return mf.CrossSection([_ccw(c) for c in contours])


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _revolve(profile, segments: int = _SEG) -> mf.Manifold:
    """Revolve an (r, z) polygon (r >= 0, points on the axis allowed) about z."""
    return _cs(profile).revolve(segments)


def _arc(cx: float, cz: float, r: float, a0: float, a1: float, n: int) -> list[tuple[float, float]]:
    return [(cx + r * math.cos(a), cz + r * math.sin(a)) for a in np.linspace(a0, a1, n)]


def _round2d(cs: mf.CrossSection, convex: float, concave: float) -> mf.CrossSection:
    # Opening rounds convex corners, closing rounds concave ones; fixed segment counts keep it deterministic.
    if convex > 0:
        cs = cs.offset(-convex, mf.JoinType.Round, 2.0, 32).offset(convex, mf.JoinType.Round, 2.0, 32)
    if concave > 0:
        cs = cs.offset(concave, mf.JoinType.Round, 2.0, 32).offset(-concave, mf.JoinType.Round, 2.0, 32)
    return cs


def _lay_x(m: mf.Manifold) -> mf.Manifold:
    """Turn a z-axis solid to lie along x (elongated things rest on their side)."""
    return m.rotate([0.0, 90.0, 0.0])


def _clean(d: dict) -> dict:
    """JSON-serialisable copy: numpy scalars and tuples to plain Python."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _clean(v)
        elif isinstance(v, (list, tuple, np.ndarray)):
            out[k] = [_clean({"x": x})["x"] for x in v]
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[k] = float(v)
        else:
            out[k] = v
    return out


# -------------------------------------------------------------------------------------------- families
# Every generator works in build units where the largest extent is about 1 and tmin is the least thickness.


def _box(rng, tmin):
    dims = [1.0, _u(rng, max(tmin, 0.3), 1.0), _u(rng, max(tmin, 0.15), 1.0)]
    dims = [dims[i] for i in rng.permutation(3)]
    return mf.Manifold.cube(dims, True), {"dims": dims}, min(dims)


def _cylinder(rng, tmin):
    ratio = math.exp(_u(rng, math.log(0.25), math.log(3.0)))  # height / diameter
    h, d = (1.0, 1.0 / ratio) if ratio >= 1 else (ratio, 1.0)
    h, d = max(h, tmin), max(d, tmin)
    return mf.Manifold.cylinder(h, d / 2, d / 2, _SEG, True), {"height": h, "diameter": d}, min(h, d)


def _sphere(rng, tmin):
    # A sphere has one shape; objects differ in tessellation orientation (and so in contact points).
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    q = trimesh.transformations.random_rotation_matrix(rng.random(3))
    m.apply_transform(q)
    return m, {"rotation": q[:3, :3].tolist()}, 1.0


def _capsule(rng, tmin):
    r = _u(rng, max(tmin / 2, 0.12), 0.33)  # radius over total length
    a = 0.5 - r  # centre of each cap
    # Revolved, not a hull of two spheres: hulls of coplanar rings can leave zero-area triangles.
    top = _arc(0.0, a, r, 0.0, math.pi / 2, 12)
    top[-1] = (0.0, 0.5)
    pts = [(x, -z) for (x, z) in reversed(top)] + top
    return _lay_x(_revolve(pts, 40)), {"radius": r, "length": 1.0}, 2 * r


def _cone(rng, tmin):
    ratio = _u(rng, 0.5, 1.8)  # height / base diameter
    h, d = (1.0, 1.0 / ratio) if ratio >= 1 else (ratio, 1.0)
    # A tiny flat tip instead of a needle point: robust contact normals at the apex.
    tip = 0.04 * d
    m = mf.Manifold.cylinder(h, d / 2, tip / 2, _SEG, False)
    return m, {"height": h, "base_diameter": d, "tip_diameter": tip}, min(h, d)


def _ellipsoid(rng, tmin):
    axes = [1.0, _u(rng, max(tmin, 0.4), 0.95), _u(rng, max(tmin, 0.3), 0.9)]
    axes = [axes[i] for i in rng.permutation(3)]
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    m.apply_scale(axes)
    return m, {"axes": axes}, min(axes)


def _superquadric(rng, tmin):
    e1, e2 = _u(rng, 0.3, 1.6), _u(rng, 0.3, 1.6)  # <1 boxy, 1 ellipsoid, >1 pinched (still convex <= 2)
    half = [0.5, _u(rng, max(tmin, 0.4) / 2, 0.5), _u(rng, max(tmin, 0.3) / 2, 0.5)]
    half = [half[i] for i in rng.permutation(3)]
    a, b, c = half

    def warp(v):
        # Radial projection of a refined cube onto the surface F = 1; F is homogeneous of degree 2/e1,
        # so the point along direction d is d * F(d)^(-e1/2). Star-shaped: topology is kept.
        d = v / np.linalg.norm(v, axis=1, keepdims=True)
        x, y, z = np.abs(d[:, 0]) / a, np.abs(d[:, 1]) / b, np.abs(d[:, 2]) / c
        f = (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1)
        return d * f[:, None] ** (-e1 / 2)

    m = mf.Manifold.cube([2.0, 2.0, 2.0], True).refine(18).warp_batch(warp)
    return m, {"e1": e1, "e2": e2, "half_axes": half}, 2 * min(half)


def _convex_hull(rng, tmin):
    for _ in range(50):
        n = int(rng.integers(8, 41))
        axes = np.array([1.0, _u(rng, 0.45, 1.0), _u(rng, 0.35, 1.0)])[rng.permutation(3)]
        if rng.random() < 0.5:  # points on an ellipsoid surface: rounder hulls
            p = rng.normal(size=(n, 3))
            p /= np.linalg.norm(p, axis=1, keepdims=True)
        else:  # points inside a box: faceted, boxy hulls
            p = rng.uniform(-1.0, 1.0, size=(n, 3))
        p = p * axes * 0.5
        hull = trimesh.convex.convex_hull(p)
        ext = hull.extents
        # Reject slivers and needles: every extent and the fill of the bounding box must be substantial.
        if ext.min() >= max(tmin, 0.3) * ext.max() and hull.volume >= 0.15 * float(np.prod(ext)):
            return mf.Manifold.hull_points(p), {"points": p.tolist()}, float(ext.min() / ext.max())
    raise _Retry("no non-degenerate hull")


def _bottle(rng, tmin):
    h = 1.0
    rb = _u(rng, max(tmin / 2, 0.14), 0.3)  # body radius
    rn = max(_u(rng, 0.3, 0.55) * rb, tmin / 2 + 0.005)  # neck radius
    hb = _u(rng, 0.45, 0.65) * h  # body height
    hs = _u(rng, 0.1, 0.2) * h  # shoulder height
    lip_h = _u(rng, 0.02, 0.04)
    lip = min(_u(rng, 0.0, 0.3) * rn, 0.02)
    fil = _u(rng, 0.1, 0.3) * rb  # base fillet
    pts = [(0.0, 0.0), (rb - fil, 0.0)]
    pts += _arc(rb - fil, fil, fil, -math.pi / 2, 0.0, 6)[1:]
    pts.append((rb, hb))
    for s in np.linspace(0, 1, 12)[1:]:  # cosine shoulder from body to neck
        pts.append((rn + (rb - rn) * 0.5 * (1 + math.cos(math.pi * s)), hb + hs * s))
    pts += [(rn, h - lip_h), (rn + lip, h - lip_h), (rn + lip, h), (0.0, h)]
    m = _revolve(pts)
    p = {"body_radius": rb, "neck_radius": rn, "body_height": hb, "shoulder_height": hs, "lip": lip}
    return m, p, 2 * rn


def _mug(rng, tmin):
    h = 1.0
    r = _u(rng, 0.32, 0.48) * h  # outer radius
    t = max(_u(rng, 0.08, 0.14) * r, tmin)  # wall
    tb = max(_u(rng, 0.06, 0.1) * h, tmin)  # bottom
    rim = t / 2
    pts = [(0.0, 0.0), (r, 0.0), (r, h - rim)]
    pts += _arc(r - rim, h - rim, rim, 0.0, math.pi, 8)[1:]  # rounded rim
    pts += [(r - t, tb), (0.0, tb)]
    cup = _revolve(pts)
    # Handle: a torus in the xz-plane centred in the wall, squashed in x; its inner half is cut away at the
    # wall mid-surface (inside solid material), so the union has no coincident faces.
    rh = max(_u(rng, 0.045, 0.07) * h, tmin / 2)  # handle tube radius (in z)
    sx = _u(rng, 0.6, 1.0)  # handle squash in x
    rh_x = max(rh * sx, tmin / 2)
    rm = _u(rng, 0.22, 0.34) * h  # handle major radius
    rm = min(rm, (h - tb) / 2 - rh - 0.04)
    rm = max(rm, rh + 0.06)
    zc = tb + (h - tb) / 2 + _u(rng, -0.03, 0.03)
    ring = mf.CrossSection.circle(1.0, 20).scale([rh_x / sx, rh]).translate([rm, 0.0])
    torus = ring.revolve(36).rotate([90.0, 0.0, 0.0]).scale([sx, 1.0, 1.0]).translate([r - t / 2, 0.0, zc])
    core = mf.Manifold.cylinder(h + 2.0, r - t / 2, r - t / 2, 37, False).translate([0, 0, -1.0])
    m = cup + (torus - core)
    p = {"radius": r, "height": h, "wall": t, "bottom": tb, "handle_tube": rh, "handle_squash": sx,
         "handle_radius": rm, "handle_z": zc}
    return m, p, min(t, tb, 2 * rh_x)


def _bowl(rng, tmin):
    ro = 0.5
    t = max(_u(rng, 0.05, 0.1), tmin)  # side wall
    tb = max(_u(rng, 0.05, 0.1), tmin)  # bottom over the flat foot
    ri = ro - t
    rim = math.radians(_u(rng, 60.0, 95.0))  # rim angle from the bottom pole (90 = hemisphere)
    foot = math.radians(_u(rng, 15.0, 35.0))  # flat foot angle
    zf, zr = -ro * math.cos(foot), -ro * math.cos(rim)
    # The inner sphere sits higher than the outer one by however much the bottom needs, so the foot can be
    # wide and the bottom still tb thick.
    ci = zf + tb + ri
    if zr - (ci - ri) < 0.1 or abs(zr - ci) >= ri:
        raise _Retry("bowl too shallow")
    a_top = math.asin((zr - ci) / ri)
    outer = [(ro * math.sin(a), -ro * math.cos(a)) for a in np.linspace(foot, rim, 16)]
    inner = [(ri * math.cos(a), ci + ri * math.sin(a)) for a in np.linspace(a_top, -math.pi / 2, 16)]
    inner[-1] = (0.0, ci - ri)
    m = _revolve([(0.0, zf)] + outer + inner)  # flat rim annulus joins outer[-1] to inner[0]
    # Thinnest wall, measured: inner surface against the outer surface and the foot.
    o = np.array([(ro * math.sin(a), -ro * math.cos(a)) for a in np.linspace(foot, rim, 200)]
                 + [(x, zf) for x in np.linspace(0, ro * math.sin(foot), 50)])
    i = np.array([(ri * math.cos(a), ci + ri * math.sin(a)) for a in np.linspace(a_top, -math.pi / 2, 200)])
    thin = float(np.sqrt(((i[:, None, :] - o[None, :, :]) ** 2).sum(-1)).min())
    p = {"outer_radius": ro, "inner_radius": ri, "inner_centre_z": ci, "bottom": tb,
         "rim_deg": math.degrees(rim), "foot_deg": math.degrees(foot)}
    return m, p, thin


def _torus(rng, tmin):
    k = _u(rng, 0.25, 0.6)  # tube / major radius
    big = 0.5 / (1 + k)
    r = max(k * big, tmin / 2)
    sz = _u(rng, 0.75, 1.3)  # elliptical tube: taller or flatter
    ring = mf.CrossSection.circle(r, 20).scale([1.0, sz]).translate([big, 0.0])
    m = ring.revolve(_SEG)
    return m, {"major_radius": big, "tube_radius": r, "tube_z_scale": sz}, 2 * r * min(1.0, sz)


def _extrude_rounded(rng, cs, arms, tmin):
    """Extrude a 2-D outline to a random depth, with optional rounded corners."""
    depth = _u(rng, max(tmin, 0.12), 0.45)
    if rng.random() < 0.5:
        rc = _u(rng, 0.1, 0.35) * min(arms) / 2
        rv = _u(rng, 0.0, 0.5) * min(arms)
        cs = _round2d(cs, rc, rv)
    else:
        rc = rv = 0.0
    m = mf.Manifold.extrude(cs, depth)
    return m, {"depth": depth, "corner_radius": rc, "inner_radius": rv}, min(min(arms), depth)


def _arm(rng, tmin, lo=0.15, hi=0.4):
    return _u(rng, max(tmin, lo), max(tmin, hi))


def _l_shape(rng, tmin):
    w, hh = 1.0, _u(rng, 0.45, 1.0)
    a1, a2 = _arm(rng, tmin, hi=0.4 * hh), _arm(rng, tmin, hi=0.4 * hh)
    cs = _cs(_rect(0, 0, w, a2), _rect(0, 0, a1, hh))
    m, p, thin = _extrude_rounded(rng, cs, [a1, a2], tmin)
    return m, {"width": w, "height": hh, "arm_widths": [a1, a2], **p}, thin


def _t_shape(rng, tmin):
    w, ln = 1.0, _u(rng, 0.5, 1.0)
    bar, stem = _arm(rng, tmin, hi=0.35 * ln), _arm(rng, tmin, hi=0.35)
    cs = _cs(_rect(-w / 2, ln - bar, w / 2, ln), _rect(-stem / 2, 0, stem / 2, ln - bar / 2))
    m, p, thin = _extrude_rounded(rng, cs, [bar, stem], tmin)
    return m, {"width": w, "length": ln, "bar": bar, "stem": stem, **p}, thin


def _u_shape(rng, tmin):
    w, hh = 1.0, _u(rng, 0.4, 1.0)
    base = _arm(rng, tmin, hi=0.35 * hh)
    a1 = _arm(rng, tmin, hi=0.3)
    a2 = a1 if rng.random() < 0.6 else _arm(rng, tmin, hi=0.3)
    if w - a1 - a2 < tmin:
        raise _Retry("no gap between the arms")
    cs = _cs(_rect(0, 0, w, base), _rect(0, 0, a1, hh), _rect(w - a2, 0, w, hh))
    m, p, thin = _extrude_rounded(rng, cs, [base, a1, a2], tmin)
    return m, {"width": w, "height": hh, "base": base, "arms": [a1, a2], **p}, min(thin, w - a1 - a2)


def _cross(rng, tmin):
    w, hh = 1.0, _u(rng, 0.6, 1.0)
    a1, a2 = _arm(rng, tmin, hi=0.3 * hh), _arm(rng, tmin, hi=0.3)
    yc = hh / 2 if rng.random() < 0.6 else _u(rng, 0.55, 0.72) * hh  # Greek (centred) or Latin cross
    cs = _cs(_rect(0, yc - a1 / 2, w, yc + a1 / 2), _rect(w / 2 - a2 / 2, 0, w / 2 + a2 / 2, hh))
    m, p, thin = _extrude_rounded(rng, cs, [a1, a2], tmin)
    return m, {"width": w, "height": hh, "bars": [a1, a2], "bar_y": yc, **p}, thin


def _wedge(rng, tmin):
    ln = 1.0
    h = _u(rng, max(tmin, 0.25), 0.75)
    apex = 0.0 if rng.random() < 0.5 else _u(rng, 0.0, 1.0)  # doorstop or general triangle
    w = _u(rng, max(tmin, 0.25), 0.9)
    tri = _cs(np.array([[0.0, 0.0], [ln, 0.0], [apex * ln, h]]))
    m = mf.Manifold.extrude(tri, w).rotate([90.0, 0.0, 0.0])  # triangle in xz, resting on a face
    return m, {"length": ln, "height": h, "apex": apex, "width": w}, min(h, w)


def _prism(rng, tmin):
    n = int(rng.integers(3, 9))
    ratio = math.exp(_u(rng, math.log(0.25), math.log(2.5)))  # height / circumdiameter
    h, d = (1.0, 1.0 / ratio) if ratio >= 1 else (ratio, 1.0)
    h = max(h, tmin)
    a = np.linspace(0, 2 * math.pi, n, endpoint=False) + _u(rng, 0, 2 * math.pi / n)
    poly = np.stack([np.cos(a), np.sin(a)], 1) * d / 2
    inradius = d / 2 * math.cos(math.pi / n)
    return mf.Manifold.extrude(_cs(poly), h), {"sides": n, "height": h, "circumdiameter": d}, min(h, 2 * inradius)


def _star_prism(rng, tmin):
    k = int(rng.integers(4, 9))
    ro = 0.5
    # Arm root width 2 ri sin(pi/k) stays >= 1.5 tmin.
    lo = max(0.4, 1.5 * tmin / (2 * ro * math.sin(math.pi / k)))
    ri = _u(rng, min(lo, 0.75), 0.7) * ro
    h = _u(rng, max(tmin, 0.12), 0.5)
    a = np.arange(2 * k) * math.pi / k
    rad = np.where(np.arange(2 * k) % 2 == 0, ro, ri)
    cs = _cs(np.stack([rad * np.cos(a), rad * np.sin(a)], 1))
    tip = _u(rng, 0.0, 0.03) if rng.random() < 0.5 else 0.0
    if tip > 0:
        cs = _round2d(cs, tip, 0.0)
    m = mf.Manifold.extrude(cs, h)
    return m, {"points": k, "outer_radius": ro, "inner_radius": ri, "height": h, "tip_radius": tip}, h


def _pyramid(rng, tmin):
    n = 4 if rng.random() < 0.6 else 3
    h = _u(rng, 0.45, 1.1)
    if n == 4:
        bx, by = 1.0, _u(rng, 0.6, 1.0)
        base = [[-bx / 2, -by / 2], [bx / 2, -by / 2], [bx / 2, by / 2], [-bx / 2, by / 2]]
    else:
        a = np.array([90.0, 210.0, 330.0]) * math.pi / 180 + _u(rng, -0.15, 0.15)
        base = (np.stack([np.cos(a), np.sin(a)], 1) * 0.58).tolist()
    off = [_u(rng, -0.12, 0.12), _u(rng, -0.12, 0.12)]  # apex a little off-centre
    pts = [[x, y, 0.0] for x, y in base] + [[off[0], off[1], h]]
    m = mf.Manifold.hull_points(np.array(pts))
    return m, {"base_sides": n, "height": h, "apex_offset": off}, h


def _frustum(rng, tmin):
    k = _u(rng, 0.3, 0.8)  # small / large radius
    ratio = _u(rng, 0.35, 1.5)  # height / large diameter
    h, d = (1.0, 1.0 / ratio) if ratio >= 1 else (ratio, 1.0)
    h = max(h, tmin)
    r0, r1 = d / 2, max(d / 2 * k, tmin / 2)
    if rng.random() < 0.3:  # upside down (a flower-pot stance)
        r0, r1 = r1, r0
    m = mf.Manifold.cylinder(h, r0, r1, _SEG, False)
    return m, {"height": h, "radius_bottom": r0, "radius_top": r1}, min(h, 2 * min(r0, r1))


def _dumbbell(rng, tmin):
    ln = 1.0
    re = _u(rng, 0.12, 0.24)  # end radius
    rb = max(_u(rng, 0.3, 0.55) * re, tmin / 2)  # bar radius
    re = max(re, rb / 0.8)  # weights stay wider than the bar when tmin forces a thick bar
    if rng.random() < 0.5:  # spherical weights: arcs joined to the bar
        a = math.asin(rb / re)
        zc = ln / 2 - re
        ts = np.linspace(-math.pi / 2 + a, math.pi / 2, 14)
        top = [(re * math.cos(t), zc + re * math.sin(t)) for t in ts]
        top[-1] = (0.0, ln / 2)
        bot = [(x, -z) for (x, z) in reversed(top)]
        pts = bot + top
        kind, w = "spheres", 2 * re
    else:  # disc weights with rounded edges
        w = _u(rng, max(tmin, 0.08), 0.2)
        f = min(0.3 * w, 0.3 * (re - rb))
        top = [(rb, ln / 2 - w)]
        top += [(re - f, ln / 2 - w)] + _arc(re - f, ln / 2 - w + f, f, -math.pi / 2, 0, 5)[1:]
        top += _arc(re - f, ln / 2 - f, f, 0, math.pi / 2, 5) + [(0.0, ln / 2)]
        bot = [(x, -z) for (x, z) in reversed(top)]
        pts = bot + top
        kind = "discs"
    m = _lay_x(_revolve(pts, 40))
    return m, {"ends": kind, "end_radius": re, "bar_radius": rb, "end_width": w, "length": ln}, 2 * rb


def _tube(rng, tmin):
    ratio = math.exp(_u(rng, math.log(0.3), math.log(2.5)))  # height / outer diameter
    h, d = (1.0, 1.0 / ratio) if ratio >= 1 else (ratio, 1.0)
    h = max(h, tmin)
    ro = d / 2
    t = min(max(_u(rng, 0.15, 0.35) * ro, tmin), 0.6 * ro)
    ring = mf.CrossSection.circle(ro, _SEG) - mf.CrossSection.circle(ro - t, _SEG)
    m = mf.Manifold.extrude(ring, h)
    return m, {"height": h, "outer_radius": ro, "wall": t}, min(t, h)


def _egg(rng, tmin):
    a = 0.5
    b = _u(rng, 0.62, 0.82) * a
    k = _u(rng, 0.08, 0.22)  # asymmetry: one end blunter
    t = np.linspace(0.0, math.pi, 33)
    pts = np.stack([b * np.sin(t) * (1 + k * np.cos(t)), a * np.cos(t)], 1)
    pts[0, 0] = pts[-1, 0] = 0.0
    m = _revolve(pts)
    lying = bool(rng.random() < 0.5)
    if lying:
        m = _lay_x(m)
    return m, {"half_length": a, "half_width": b, "asymmetry": k, "lying": lying}, 2 * b


def _rounded_box(rng, tmin):
    dims = np.array([1.0, _u(rng, max(tmin, 0.3), 1.0), _u(rng, max(tmin, 0.2), 0.9)])[rng.permutation(3)]
    rr = _u(rng, 0.15, 0.9) * float(dims.min()) / 2  # edge radius
    half = dims / 2
    inner = half - rr
    f = 0.35  # share of each face's grid spent on the rounded band, so small radii stay smooth

    def warp(q):
        # A refined cube, regridded so the band |q| > 1 - f maps onto the rounding, then pushed out from the
        # inner box along the offset direction: point = clip + rr * unit offset. Injective, so still manifold.
        aq = np.abs(q)
        g = np.where(aq <= 1 - f, q * inner / (1 - f), np.sign(q) * (inner + (aq - (1 - f)) / f * rr))
        c = np.clip(g, -inner, inner)
        d = g - c
        return c + rr * d / np.linalg.norm(d, axis=1, keepdims=True)

    m = mf.Manifold.cube([2.0, 2.0, 2.0], True).refine(14).warp_batch(warp)
    return m, {"dims": dims.tolist(), "edge_radius": rr}, float(dims.min())


def _vase(rng, tmin):
    h = 1.0
    r0 = _u(rng, 0.18, 0.3)
    amps = [_u(rng, -0.35, 0.35) for _ in range(3)]
    phases = [_u(rng, 0, 2 * math.pi) for _ in range(3)]
    z = np.linspace(0.0, h, 24)
    r = r0 * (1 + sum(a * np.sin((i + 1) * math.pi * z / h + p) for i, (a, p) in enumerate(zip(amps, phases))))
    r = np.clip(r, max(tmin, 0.08), 0.48)
    pts = [(0.0, 0.0)] + list(zip(r.tolist(), z.tolist()))
    depth = _u(rng, 0.0, 0.3) if rng.random() < 0.6 else 0.0
    mouth = 0.0
    if depth > 0:  # a shallow mouth recess, keeping a wall >= tmin around it
        mouth = float(r[z >= h - depth - 1e-9].min()) - tmin
        if mouth < tmin:
            depth = 0.0
    if depth > 0:
        pts += [(mouth, h), (mouth, h - depth), (0.0, h - depth)]
    else:
        pts += [(0.0, h)]
    m = _revolve(pts)
    p = {"radius": r0, "amplitudes": amps, "phases": phases, "mouth_radius": mouth, "mouth_depth": depth}
    return m, p, 2 * float(r.min())


def _hourglass(rng, tmin):
    h = 1.0
    big = _u(rng, 0.2, 0.4)
    waist = max(_u(rng, 0.2, 0.5) * big, tmin / 2)
    pw = _u(rng, 1.0, 2.5)
    cap_r = big * _u(rng, 1.0, 1.2) if rng.random() < 0.5 else 0.0
    cap_h = _u(rng, max(tmin, 0.04), 0.08) if cap_r else 0.0
    z = np.linspace(cap_h, h - cap_h, 25)
    r = waist + (big - waist) * np.abs(2 * (z - h / 2) / (h - 2 * cap_h)) ** pw
    pts = [(0.0, 0.0)]
    if cap_r:
        pts += [(cap_r, 0.0), (cap_r, cap_h)]
    pts += list(zip(r.tolist(), z.tolist()))
    if cap_r:
        pts += [(cap_r, h - cap_h), (cap_r, h)]
    pts += [(0.0, h)]
    m = _revolve(pts)
    return m, {"radius": big, "waist": waist, "power": pw, "cap_radius": cap_r, "cap_height": cap_h}, 2 * waist


def _mushroom(rng, tmin):
    rc = 0.5
    rs = _u(rng, 0.25, 0.5) * rc
    rs = max(rs, tmin / 2)
    hs = _u(rng, 0.3, 0.6)
    rim = _u(rng, max(tmin, 0.04), 0.1)
    hc = _u(rng, 0.15, 0.45)
    flare = rs * _u(rng, 1.0, 1.3)
    pts = [(0.0, 0.0), (flare, 0.0), (rs, 0.1 * hs), (rs, hs), (rc, hs), (rc, hs + rim)]
    pts += [(rc * math.cos(t), hs + rim + hc * math.sin(t)) for t in np.linspace(0, math.pi / 2, 14)[1:]]
    pts[-1] = (0.0, hs + rim + hc)
    m = _revolve(pts)
    return m, {"cap_radius": rc, "stem_radius": rs, "stem_height": hs, "cap_height": hc, "rim": rim}, min(rim, 2 * rs)


def _hammer(rng, tmin):
    s = _u(rng, max(tmin, 0.14), 0.24)  # head cross-section
    wh = _u(rng, 0.3, 0.6)  # head length (across the handle)
    rh = max(_u(rng, 0.28, 0.42) * s, tmin / 2)  # handle radius
    lh = 1.0 - s / 2
    handle = _lay_x(mf.Manifold.cylinder(lh, rh, rh, 24, False))
    if rng.random() < 0.5:
        head = mf.Manifold.cube([s, wh, s], True)
        kind = "box"
    else:
        head = mf.Manifold.cylinder(wh, s / 2, s / 2, 32, True).rotate([90.0, 0.0, 0.0])
        kind = "cylinder"
    m = handle + head.translate([lh, 0.0, 0.0])
    return m, {"head": kind, "head_size": s, "head_length": wh, "handle_radius": rh}, min(2 * rh, s)


def _banana(rng, tmin):
    sweep = math.radians(_u(rng, 50.0, 140.0))
    rmax = _u(rng, max(tmin / 2, 0.07), 0.13)
    rend = max(_u(rng, 0.35, 0.6) * rmax, tmin / 2)
    n = 9
    # Arc whose chord plus end balls is about 1; radius tapers from the middle to the ends.
    rc = (0.5 - rend) / math.sin(sweep / 2)
    ang = np.linspace(-sweep / 2, sweep / 2, n)
    cen = np.stack([rc * np.sin(ang), rc * np.cos(ang) - rc, np.zeros(n)], 1)
    rad = rend + (rmax - rend) * np.sin(np.linspace(0, math.pi, n))
    balls = [mf.Manifold.sphere(float(r), 16).translate(c.tolist()) for c, r in zip(cen, rad)]
    segs = [mf.Manifold.batch_hull([balls[i], balls[i + 1]]) for i in range(n - 1)]
    m = mf.Manifold.batch_boolean(segs, mf.OpType.Add)
    return m, {"sweep_deg": math.degrees(sweep), "max_radius": rmax, "end_radius": rend}, 2 * rend


_DEFS: list[tuple[str, str, Generator]] = [
    ("box", "rectangular block with random side ratios", _box),
    ("cylinder", "solid cylinder, flat puck to tall rod", _cylinder),
    ("sphere", "sphere (icosphere, random tessellation orientation)", _sphere),
    ("capsule", "cylinder with hemispherical caps, lying along x", _capsule),
    ("cone", "upright cone with a small flat tip, squat to slender", _cone),
    ("ellipsoid", "scaled icosphere with three random semi-axes", _ellipsoid),
    ("superquadric", "superellipsoid, exponents 0.3-1.6 (boxy to pinched)", _superquadric),
    ("convex_hull", "convex hull of 8-40 random points (rejects slivers)", _convex_hull),
    ("bottle", "revolved bottle: filleted body, cosine shoulder, neck and lip", _bottle),
    ("mug", "cup with rounded rim, thick bottom and a fused torus-segment handle", _mug),
    ("bowl", "revolved thick-walled spherical bowl with a flat foot", _bowl),
    ("torus", "ring with a thick, possibly elliptical tube", _torus),
    ("l_shape", "extruded L of two bars, optionally rounded corners", _l_shape),
    ("wedge", "triangular prism resting on a face (doorstop or general triangle)", _wedge),
    ("prism", "regular n-gon prism, n = 3..8", _prism),
    ("frustum", "truncated cone, sometimes upside down", _frustum),
    ("dumbbell", "two spherical or disc weights joined by a bar, lying along x", _dumbbell),
    ("star_prism", "extruded 4-8 pointed star, optionally rounded tips", _star_prism),
    ("t_shape", "extruded T of a bar and a stem, optionally rounded", _t_shape),
    ("pyramid", "square/rectangular or triangular pyramid, apex slightly off-centre", _pyramid),
    ("tube", "thick-walled hollow cylinder, ring to pipe", _tube),
    ("cross", "extruded Greek or Latin cross, optionally rounded", _cross),
    ("u_shape", "extruded U of a base and two arms, optionally rounded", _u_shape),
    ("egg", "asymmetric revolved ovoid, upright or lying", _egg),
    ("rounded_box", "block with spherical-rounded edges and corners", _rounded_box),
    ("vase", "solid revolved wavy profile, optional mouth recess", _vase),
    ("hourglass", "revolved double bulb with a narrow waist, optional end discs", _hourglass),
    ("mushroom", "stem with a flared foot under a domed cap", _mushroom),
    ("hammer", "cylindrical handle with a box or cylinder head", _hammer),
    ("banana", "curved, tapered tube (union of hulled spheres along an arc)", _banana),
]

FAMILIES: dict[str, Family] = {n: Family(n, d, g) for n, d, g in _DEFS}


def family_names() -> list[str]:
    return list(FAMILIES)


def describe() -> list[tuple[str, str]]:
    """(name, description) of every family, in registry order (for docs)."""
    return [(f.name, f.description) for f in FAMILIES.values()]


class _Retry(Exception):
    """A generator drew parameters it cannot build; generate() tries the next sub-seed."""


def _require(family: str) -> Family:
    if family not in FAMILIES:
        raise UgtError(f"unknown object family '{family}': choose one of {', '.join(FAMILIES)}")
    return FAMILIES[family]


def _to_arrays(solid) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(solid, trimesh.Trimesh):
        return np.asarray(solid.vertices, np.float64), np.asarray(solid.faces, np.int64)
    if solid.status() != mf.Error.NoError or solid.is_empty():
        raise _Retry(f"manifold failed: {solid.status()}")
    mesh = solid.to_mesh64()
    return np.asarray(mesh.vert_properties, np.float64)[:, :3], np.asarray(mesh.tri_verts, np.int64)


def _problem(mesh: trimesh.Trimesh) -> str | None:
    """Why the mesh is unusable, or None."""
    if len(mesh.faces) > MAX_FACES:
        return f"{len(mesh.faces)} faces > {MAX_FACES}"
    if not np.isfinite(mesh.vertices).all():
        return "non-finite vertices"
    if not mesh.is_watertight:
        return "not watertight"
    if not mesh.is_winding_consistent:
        return "inconsistent winding"
    if not mesh.volume > 0:
        return "non-positive volume"
    if mesh.body_count != 1:
        return f"{mesh.body_count} bodies"
    if np.any(mesh.area_faces <= 0):
        return "degenerate faces"
    return None


def generate(family: str, seed: int, index: int, size: float) -> tuple[trimesh.Trimesh, dict]:
    """Object ``index`` of ``family`` for library ``seed``, with largest extent ``size`` metres.

    Deterministic in (family, seed, index, size). Shape parameters depend on (seed, family, index) only;
    size only sets how thin parts may get (MIN_THICKNESS, honoured down to sizes of about 2 cm).
    Returns (mesh, params); params (JSON-serialisable) holds the drawn parameters in build units, their
    scale to metres ``build_to_m``, the thinnest designed part ``min_feature_m`` and the retry ``attempt``.
    """
    fam = _require(family)
    size = float(size)
    if not (size > 0 and math.isfinite(size)):
        raise UgtError(f"object size must be a positive number of metres, got {size}")
    # Build units have largest extent ~1; the margin covers shapes whose extent ends up a little below 1.
    tmin = min(MIN_THICKNESS * 1.1 / size, 0.3)
    why = "not tried"
    for attempt in range(_ATTEMPTS):
        tm = tmin
        for _ in range(3):  # same draws, thicker tmin, when the built extent came out above 1
            rng = _rng(seed, family, index, f"shape{attempt}")
            try:
                solid, params, thin = fam.generator(rng, tm)
                v, f = _to_arrays(solid)
            except (_Retry, ValueError, ArithmeticError) as e:  # unbuildable draw: next sub-seed
                why = f"{type(e).__name__}: {e}"
                break
            lo, hi = v.min(0), v.max(0)
            ext = float((hi - lo).max())
            if not ext > 0:
                why = "empty"
                break
            scale = size / ext
            min_feature = float(thin) * scale
            if min_feature < MIN_THICKNESS * (1 - 1e-6) and tm < 0.3:
                why = f"thinnest part {min_feature * 1000:.2f} mm < {MIN_THICKNESS * 1000:.0f} mm"
                tm = min(tm * MIN_THICKNESS / max(min_feature, 1e-9) * 1.02, 0.3)
                continue
            v = (v - (lo + hi) / 2) * scale
            mesh = trimesh.Trimesh(v, f, process=False, validate=False)
            why = _problem(mesh)
            if why is not None:
                break
            out = _clean(params)
            out.update(family=family, seed=int(seed), index=int(index), size=size, attempt=attempt,
                       build_to_m=scale, min_feature_m=min_feature, faces=int(len(f)))
            return mesh, out
    raise UgtError(f"object family '{family}' failed to build object {index} (seed {seed}) in "
                   f"{_ATTEMPTS} attempts: {why}")


def draw_size(seed: int, family: str, index: int, min_size: float, max_size: float) -> float:
    """Largest extent (metres) of object ``index`` of ``family``: uniform in [min_size, max_size], deterministic."""
    lo, hi = float(min_size), float(max_size)
    if hi < lo:
        raise UgtError(f"max_size {hi} is below min_size {lo}")
    if hi == lo:
        return lo
    return float(min(hi, max(lo, _rng(seed, family, index, "size").uniform(lo, hi))))
