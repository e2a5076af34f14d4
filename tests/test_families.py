"""Procedural object families: validity, determinism, variety, and the API the library pipeline relies on."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ugt import UgtError
from ugt.assets import families as F

SEEN = ["box", "cylinder", "sphere", "capsule", "cone", "ellipsoid", "superquadric", "convex_hull", "bottle",
        "mug", "bowl", "torus", "l_shape", "wedge", "prism", "frustum", "dumbbell", "star_prism"]
HELD_OUT = ["t_shape", "pyramid", "tube", "cross", "u_shape", "egg"]


def test_registry():
    names = F.family_names()
    assert len(names) >= 24
    assert len(set(names)) == len(names)
    assert set(SEEN + HELD_OUT) <= set(names)
    assert list(F.FAMILIES) == names
    for name, fam in F.FAMILIES.items():
        assert fam.name == name and fam.description and callable(fam.generator)
    assert F.describe() == [(f.name, f.description) for f in F.FAMILIES.values()]


@pytest.mark.parametrize("family", F.family_names())
def test_meshes_are_valid(family):
    for index, size in [(0, 0.04), (1, 0.15), (2, 0.09), (3, 0.04)]:
        mesh, params = F.generate(family, 0, index, size)
        where = f"{family}[{index}] size {size}"
        assert mesh.is_watertight, where
        assert mesh.is_winding_consistent, where
        assert mesh.volume > 0, where
        assert mesh.body_count == 1, where
        assert 4 <= len(mesh.faces) <= F.MAX_FACES, where
        assert np.isfinite(mesh.vertices).all(), where
        lo, hi = mesh.bounds
        assert abs((hi - lo).max() - size) <= 1e-9 * size, where
        assert np.abs((lo + hi) / 2).max() <= 1e-9 * size, where
        # Consistent winding plus positive signed volume means outward normals; the bbox bounds the volume.
        assert mesh.volume <= np.prod(hi - lo) * (1 + 1e-9), where
        assert params["min_feature_m"] >= F.MIN_THICKNESS * (1 - 1e-6), where
        assert params["family"] == family and params["size"] == size
        json.dumps(params)  # the library pipeline stores params as JSON


@pytest.mark.parametrize("family", F.family_names())
def test_deterministic_and_varied(family):
    a, pa = F.generate(family, 7, 3, 0.1)
    b, pb = F.generate(family, 7, 3, 0.1)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert pa == pb
    c, _ = F.generate(family, 7, 4, 0.1)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    d, _ = F.generate(family, 8, 3, 0.1)  # another library seed gives other objects
    assert a.vertices.shape != d.vertices.shape or not np.array_equal(a.vertices, d.vertices)


def _digest(families, n):
    import hashlib

    h = hashlib.sha256()
    for fam in families:
        for i in range(n):
            m, _ = F.generate(fam, 1, i, 0.08)
            h.update(m.vertices.tobytes())
            h.update(m.faces.tobytes())
    return h.hexdigest()


def test_deterministic_across_processes():
    # A fresh interpreter with another str-hash salt must build the same bytes (no use of hash()).
    fams = ["mug", "bowl", "superquadric", "convex_hull", "banana", "u_shape"]
    code = ("import sys; sys.path.insert(0, %r); import test_families as t; print(t._digest(%r, 2))"
            % (os.path.dirname(__file__), fams))
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _digest(fams, 2)


def test_unknown_family():
    with pytest.raises(UgtError, match="unknown object family 'teapot'") as e:
        F.generate("teapot", 0, 0, 0.1)
    assert "box" in str(e.value)


def test_bad_size():
    with pytest.raises(UgtError):
        F.generate("box", 0, 0, 0.0)


def test_draw_size():
    sizes = [F.draw_size(0, fam, i, 0.04, 0.15) for fam in ("box", "mug") for i in range(50)]
    assert all(0.04 <= s <= 0.15 for s in sizes)
    assert len(set(sizes)) == len(sizes)
    assert sizes == [F.draw_size(0, fam, i, 0.04, 0.15) for fam in ("box", "mug") for i in range(50)]
    assert F.draw_size(1, "box", 0, 0.04, 0.15) != F.draw_size(0, "box", 0, 0.04, 0.15)
    assert F.draw_size(0, "box", 0, 0.07, 0.07) == 0.07
    assert isinstance(F.draw_size(0, "box", 0, 0.04, 0.15), float)
    with pytest.raises(UgtError):
        F.draw_size(0, "box", 0, 0.15, 0.04)
