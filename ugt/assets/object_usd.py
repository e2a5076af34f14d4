"""Write one library object as a USD rigid body (usd-core), and read back what Newton makes of it.

Layout of ``object.usda`` (z up, metres, kilograms; the prim frame is the object frame):

- ``/Object``                 Xform, defaultPrim; UsdPhysics RigidBodyAPI + MassAPI with the authored mass,
                              centerOfMass (0, 0, 0), diagonalInertia and principalAxes (inertia = R diag R^T)
- ``/Object/Visual``          the watertight mesh, purpose render (no collider)
- ``/Object/Collision/piece_XXX``  one convex Mesh per piece: CollisionAPI + MeshCollisionAPI with
                              approximation "convexHull", purpose guide, bound to the physics material
- ``/Object/PhysicsMaterial`` UsdPhysics MaterialAPI: static and dynamic friction 1, restitution 0

Newton's ``add_usd`` takes the authored MassAPI values over anything it could compute from the colliders
(authored mass > density), so the body's mass and inertia are exactly the ones in ``meta.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh


def new_stage(path, root: str):
    """A new z-up stage in metres and kilograms whose default prim is the Xform ``/<root>``: (stage, root)."""
    from pxr import Usd, UsdGeom, UsdPhysics

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    xform = UsdGeom.Xform.Define(stage, f"/{root}")
    stage.SetDefaultPrim(xform.GetPrim())
    return stage, xform


def _mesh_prim(stage, path: str, mesh: trimesh.Trimesh):
    from pxr import Gf, UsdGeom, Vt

    prim = UsdGeom.Mesh.Define(stage, path)
    pts = np.asarray(mesh.vertices, dtype=np.float32)
    prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, dtype=np.int32).ravel()))
    prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # triangles as they are, not a subdivision cage
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    prim.CreateExtentAttr([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])
    return prim


def write_object_usd(
    path: Path,
    *,
    name: str,
    mesh: trimesh.Trimesh,
    pieces: list[trimesh.Trimesh],
    mass: float,
    diag_inertia: np.ndarray,
    principal_quat: np.ndarray,
    friction: float = 1.0,
    density: float = 500.0,
) -> None:
    """Author ``path`` (.usda) for one rigid object; ``principal_quat`` is (w, x, y, z)."""
    from pxr import Gf, UsdGeom, UsdPhysics, UsdShade

    stage, root = new_stage(path, "Object")
    root.GetPrim().SetCustomDataByKey("ugt:id", name)

    UsdPhysics.RigidBodyAPI.Apply(root.GetPrim())
    mass_api = UsdPhysics.MassAPI.Apply(root.GetPrim())
    mass_api.CreateMassAttr(float(mass))
    mass_api.CreateCenterOfMassAttr(Gf.Vec3f(0.0, 0.0, 0.0))
    mass_api.CreateDiagonalInertiaAttr(Gf.Vec3f(*map(float, diag_inertia)))
    w, x, y, z = map(float, principal_quat)
    mass_api.CreatePrincipalAxesAttr(Gf.Quatf(w, x, y, z))

    material = UsdShade.Material.Define(stage, "/Object/PhysicsMaterial")
    mat_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    mat_api.CreateStaticFrictionAttr(float(friction))
    mat_api.CreateDynamicFrictionAttr(float(friction))
    mat_api.CreateRestitutionAttr(0.0)
    mat_api.CreateDensityAttr(float(density))

    visual = _mesh_prim(stage, "/Object/Visual", mesh)
    visual.CreatePurposeAttr(UsdGeom.Tokens.render)

    UsdGeom.Scope.Define(stage, "/Object/Collision")
    for i, piece in enumerate(pieces):
        prim = _mesh_prim(stage, f"/Object/Collision/piece_{i:03d}", piece)
        prim.CreatePurposeAttr(UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(prim.GetPrim())
        UsdPhysics.MeshCollisionAPI.Apply(prim.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(
            material, UsdShade.Tokens.weakerThanDescendants, "physics"  # the purpose UsdPhysics reads
        )
    stage.GetRootLayer().Save()


def newton_readback(path: Path) -> dict:
    """Load ``path`` with ``newton.ModelBuilder().add_usd``: body count, mass, inertia, collision shapes.

    Heavy (imports Newton/Warp); for tests and checks, not for the build.
    """
    import newton

    builder = newton.ModelBuilder()
    builder.add_usd(str(path))
    collide = int(newton.ShapeFlags.COLLIDE_SHAPES)
    flags = [int(f) for f in builder.shape_flags]
    n_collide = sum(1 for f in flags if f & collide)
    mu = [float(builder.shape_material_mu[i]) for i, f in enumerate(flags) if f & collide]
    return {
        "bodies": builder.body_count,
        "mass": float(builder.body_mass[0]) if builder.body_count else 0.0,
        "inertia": np.array(builder.body_inertia[0], dtype=np.float64).reshape(3, 3) if builder.body_count else None,
        "com": np.array(builder.body_com[0], dtype=np.float64) if builder.body_count else None,
        "collision_shapes": n_collide,
        "shapes": len(flags),
        "friction": mu,
    }
