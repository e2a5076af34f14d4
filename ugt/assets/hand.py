"""The Shadow Hand asset: a palm-rooted MJCF and USD built from gymnasium-robotics' OpenAI Shadow Hand.

Choices:

* **The palm is the root.** The source model hangs the hand from a mount and a forearm through two wrist
  joints (WRJ1, WRJ0). UniGraspTransformer drives the palm directly with a 6-d wrist force/torque, so we
  delete mount, forearm, wrist body and both wrist joints (with their tendons, actuators and sensors) and
  give the palm a free joint. What remains: 23 bodies (palm + 22 finger links), 22 hinge joints,
  18 position actuators (MJCF ``kp = 1``), primitive colliders only (boxes and capsules; the forearm's
  mesh collider leaves with the forearm, and the 1 mm placeholder boxes on thbase/thhub are dropped).
  Visual meshes are optional: ``visual_meshes=True`` copies the 9 STL files it uses into ``meshes/``.
* **The 36 stroke-limit tendons are dropped** (two per joint, ``T_FFJ3r`` ...): they have no stiffness,
  damping or friction, and their limits lie beyond what the joints can reach inside their own ranges (by at
  least 0.05 rad of joint angle; :func:`_inert_tendons` checks each), so they never act. Kept, each cost the
  solver a tendon per world and step, and Newton's ``replicate`` their attributes per world. Newton's USD importer
  reads no tendons either, so both files now carry the same joints and limits.
* **Names** drop the ``robot0:`` prefix (``FFJ3``, ``ffdistal``); the MJCF classes become ``hand``,
  ``visual`` and ``collision`` so that Newton's ``add_mjcf`` defaults sort visuals from colliders.
* **The J0 = J1 coupling.** The source MJCF spells it as fixed tendons (``0.00705*J0 - 0.00805*J1`` kept
  in +-0.001, i.e. J0 ~ 1.14*J1 with slack). Newton keeps MJCF tendons only as ``mujoco:tendon_*``
  custom attributes (SolverMuJoCo alone reads them) and its USD importer reads none. So the coupling is
  an exact mimic ``J0 = 0 + 1.0 * J1`` (table in ``assets/hand.yaml``), the same in both files:
  the MJCF replaces the four ``T_*J1c`` tendons by ``<equality><joint>`` rows (MuJoCo enforces them;
  ``add_mjcf`` turns them into Newton's legacy ``constraint_mimic`` table), and the USD puts
  ``NewtonMimicAPI`` on the follower (``add_usd`` -> ``ModelBuilder.set_joint_mimic``). :func:`add_hand`
  also sets the per-joint mimic on the MJCF path, because only SolverMuJoCo/Steel read the legacy table
  (Featherstone, XPBD, VBD and semi-implicit read ``joint_mimic_*``; MuJoCo/Steel skip the duplicate).
  Coef 1.0, not 1.14: 1.14 would push J0 into its 1.571 limit once J1 > 1.376.
* **Drives.** ``<position kp=1>`` actuators (MuJoCo's own writer turns them into ``<general>``, which Newton
  would read as direct-ctrl actuators, so we write them back) -> ``joint_target_ke = 1``, POSITION mode;
  USD: ``DriveAPI:angular`` with stiffness per degree and ``maxForce`` = MJCF ``forcerange``
  (:func:`add_hand` copies forcerange into ``joint_effort_limit`` for the MJCF too). Joint damping 0.1,
  armature 0.001 and friction 0.001 ride along (USD: ``NewtonJointAPI``). The USD needs the
  ``newton-usd-schemas`` package (Newton's ``add_usd`` refuses to run without it).
* **Versus the authors' Isaac Gym setup:** they load the same OpenAI hand with PhysX fixed tendons and
  a free palm actor; here the coupling is an exact mimic, collisions are Newton's (the MJCF's 19 explicit
  finger/thumb contact pairs survive only in the MJCF path, see :func:`add_hand`), and gravity/damping
  of the palm (theirs: gravity off, damping 100, palm 4 kg) are the environment's to set, not the asset's.
"""

from __future__ import annotations

import functools
import json
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ugt import UgtError, package_file

_PREFIX = "robot0:"
# Source class names -> ours (Newton's add_mjcf sorts geoms by the class names "visual"/"collision").
_CLASS_RENAMES = {"robot0:asset_class": "hand", "robot0:D_Vizual": "visual", "robot0:DC_Hand": "collision"}
_MESH_FILES = ("palm.stl", "knuckle.stl", "F3.stl", "F2.stl", "F1.stl", "lfmetacarpal.stl",
               "TH3_z.stl", "TH2_z.stl", "TH1_z.stl")
FREE_JOINT = "palm_free"


# --------------------------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class HandSpec:
    """The hand's tables from ``assets/hand.yaml`` (all angles in rad, offsets in m)."""

    joint_names: tuple[str, ...]          # 22, FF3..0, MF3..0, RF3..0, LF4..0, TH4..0
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    actuated: tuple[str, ...]             # 18, action order
    couplings: tuple[tuple[str, str, float, float], ...]  # (follower, leader, coef, offset)
    palm: str
    fingertips: tuple[str, ...]           # ff, mf, rf, lf, th distal
    q_open: tuple[float, ...]             # 22
    keypoint_bodies: tuple[str, ...]      # 36
    keypoint_offsets: tuple[tuple[float, float, float], ...]  # 36, in the body's frame
    start_pos: tuple[float, float, float]
    start_quat_xyzw: tuple[float, float, float, float]

    @property
    def passive(self) -> tuple[str, ...]:
        return tuple(c[0] for c in self.couplings)


@functools.lru_cache(maxsize=1)
def hand_spec() -> HandSpec:
    """Load and check ``assets/hand.yaml`` (installed as ``ugt.resources``)."""
    import yaml

    d = yaml.safe_load(package_file("ugt.resources", "hand.yaml").read_text())
    joints = d["joints"]
    kp = d["keypoints"]
    spec = HandSpec(
        joint_names=tuple(j[0] for j in joints),
        joint_lower=tuple(float(j[1]) for j in joints),
        joint_upper=tuple(float(j[2]) for j in joints),
        actuated=tuple(d["actuated"]),
        couplings=tuple((c["follower"], c["leader"], float(c["coef"]), float(c["offset"])) for c in d["couplings"]),
        palm=d["palm"],
        fingertips=tuple(d["fingertips"]),
        q_open=tuple(float(x) for x in d["q_open"]),
        keypoint_bodies=tuple(k[0] for k in kp),
        keypoint_offsets=tuple((float(k[1]), float(k[2]), float(k[3])) for k in kp),
        start_pos=tuple(float(x) for x in d["start_pos"]),
        start_quat_xyzw=tuple(float(x) for x in d["start_quat_xyzw"]),
    )
    # The data file is ours: a wrong count is a bug in it, so assert rather than UgtError.
    assert len(spec.joint_names) == 22 and len(spec.actuated) == 18 and len(spec.q_open) == 22
    assert len(spec.keypoint_bodies) == 36 and len(spec.fingertips) == 5
    assert set(spec.actuated) | set(spec.passive) == set(spec.joint_names)
    return spec


# --------------------------------------------------------------------------------------------- MJCF


def _source_dir() -> Path:
    import importlib.util

    # find_spec locates the package without importing it (its import registers envs and prints notices).
    found = importlib.util.find_spec("gymnasium_robotics")
    if found is None or not found.submodule_search_locations:
        raise UgtError("gymnasium-robotics is not installed: `pip install gymnasium-robotics` (it ships the hand)")
    d = Path(list(found.submodule_search_locations)[0]) / "envs" / "assets"
    if not (d / "hand" / "robot.xml").is_file():
        raise UgtError(f"no Shadow Hand MJCF under {d}/hand: reinstall gymnasium-robotics")
    return d


TENDON_SLACK_RAD = 0.05  # a tendon limit this far (joint angle) beyond every joint limit it spans never engages


def _inert_tendons(spec) -> list[str]:
    """The fixed tendons that cannot act: no stiffness, damping, friction or armature, and a limit that the joints
    cannot reach inside their own ranges (with ``TENDON_SLACK_RAD`` to spare). The OpenAI hand has 36, two per
    joint (its real tendons' stroke limits): each costs SolverMuJoCo a tendon row per world and step and Newton's
    ``replicate`` 28 custom attributes per world (the hand's 2,043 attribute entries drop to 1,011), for no force."""
    import mujoco

    m = spec.compile()
    inert = []
    for t in range(m.ntendon):
        joints = range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t])
        if any(m.wrap_type[w] != mujoco.mjtWrap.mjWRAP_JOINT for w in joints):
            continue
        if m.tendon_stiffness[t] or m.tendon_damping[t] or m.tendon_frictionloss[t] or m.tendon_armature[t]:
            continue
        if not all(m.jnt_limited[m.wrap_objid[w]] for w in joints):
            continue
        coef = np.array([m.wrap_prm[w] for w in joints])
        lo, hi = np.array([m.jnt_range[m.wrap_objid[w]] for w in joints]).T
        reach = (np.minimum(coef * lo, coef * hi).sum(), np.maximum(coef * lo, coef * hi).sum())
        spare = TENDON_SLACK_RAD * np.abs(coef).sum()
        r = m.tendon_range[t]
        if not m.tendon_limited[t] or (r[0] < reach[0] - spare and reach[1] + spare < r[1]):
            inert.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, t))
    return inert


def _hand_xml(visual_meshes: bool) -> str:
    """The palm-rooted MJCF as one XML string (meshdir ``meshes``)."""
    import mujoco

    src = _source_dir()
    # A wrapper like the gymnasium-robotics scenes (reach.xml) but with only the hand, absolute includes.
    wrapper = (
        f'<mujoco model="shadow_hand"><compiler angle="radian" coordinate="local" meshdir="{src / "stls" / "hand"}"/>'
        f'<include file="{src / "hand" / "shared.xml"}"/>'
        f'<asset><include file="{src / "hand" / "shared_asset.xml"}"/></asset>'
        f'<worldbody><include file="{src / "hand" / "robot.xml"}"/></worldbody></mujoco>'
    )
    with tempfile.TemporaryDirectory() as tmp:
        wpath = Path(tmp) / "wrapper.xml"
        wpath.write_text(wrapper)
        spec = mujoco.MjSpec.from_file(str(wpath))
    # Everything that refers to the wrist, plus sensors (touch sites, joint sensors: ugt reads state directly).
    for t in list(spec.tendons):
        if "WRJ" in t.name:
            spec.delete(t)
    for a in list(spec.actuators):
        if "WRJ" in a.name:
            spec.delete(a)
    # The J0-J1 coupling: the J1c tendons become joint equalities J0 = offset + coef*J1, which MuJoCo
    # enforces and Newton's add_mjcf turns into mimic joints (the same thing add_usd reads from NewtonMimicAPI).
    for follower, leader, coef, offset in hand_spec().couplings:
        spec.delete(spec.tendon(f"{_PREFIX}T_{leader}c"))
        eq = spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name=f"{_PREFIX}E_{follower}",
                               name1=_PREFIX + follower, name2=_PREFIX + leader)
        eq.data[:5] = [offset, coef, 0.0, 0.0, 0.0]
    for name in _inert_tendons(spec):
        spec.delete(spec.tendon(name))
    for s in list(spec.sensors):
        spec.delete(s)
    for s in list(spec.sites):
        if "Tch_" in s.name:
            spec.delete(s)
    # Forearm and wrist geoms go here (their bodies go below); the 1 mm thbase/thhub boxes would collide.
    for g in ("robot0:V_forearm", "robot0:C_forearm", "robot0:V_wrist", "robot0:C_wrist",
              "robot0:V_thbase", "robot0:V_thhub"):
        spec.delete(spec.geom(g))
    for m in ("robot0:forearm", "robot0:forearm_cvx", "robot0:wrist"):
        spec.delete(spec.mesh(m))
    # Scene leftovers of shared_asset.xml (skybox, floor, object materials).
    for m in list(spec.materials):
        if m.name not in ("robot0:MatColl", "robot0:MatViz"):
            spec.delete(m)
    for t in list(spec.textures):
        spec.delete(t)
    if not visual_meshes:
        for g in list(spec.geoms):
            if g.type == mujoco.mjtGeom.mjGEOM_MESH:
                spec.delete(g)
        for m in list(spec.meshes):
            spec.delete(m)
    xml = spec.to_xml()  # to_xml compiles, so the source meshdir stays until the end

    # Re-parent: MjSpec cannot move a body within one spec (attach_body duplicates assets and defaults),
    # so lift the palm out of mount/forearm/wrist in the flattened XML, then recompile it with MjSpec.
    root = ET.fromstring(xml)
    root.set("model", "shadow_hand")
    world = root.find("worldbody")
    mount = world.find("body")
    palm = mount.find(".//body[@name='robot0:palm']")
    world.remove(mount)
    for j in palm.findall("joint"):
        palm.remove(j)
    palm.set("childclass", "robot0:asset_class")  # it was inherited from the forearm
    for k in ("pos", "quat", "euler", "axisangle"):
        palm.attrib.pop(k, None)
    free = ET.Element("joint", {"name": _PREFIX + FREE_JOINT, "class": "robot0:free"})
    first_geom = next((i for i, c in enumerate(palm) if c.tag != "inertial"), len(palm))
    palm.insert(first_geom, free)
    world.append(palm)
    # to_xml writes <position> actuators as <general> with bias terms, which Newton's add_mjcf reads as
    # direct-ctrl actuators; as <position kp> they become joint_target_ke + POSITION mode (MuJoCo: the same).
    for act in root.find("actuator"):
        bias = [float(x) for x in act.get("biasprm", "0 0").split()]
        assert act.tag == "general" and act.get("biastype") == "affine" and bias[0] == 0.0, act.attrib
        act.tag = "position"
        act.attrib = {k: act.get(k) for k in ("name", "class", "joint", "ctrlrange", "forcerange") if act.get(k)}
        act.set("kp", repr(-bias[1]))
    xml = ET.tostring(root, encoding="unicode")
    for old, new in _CLASS_RENAMES.items():
        xml = xml.replace(f'"{old}"', f'"{new}"')
    xml = xml.replace(_PREFIX, "")
    # Compile as a check, but write our XML, not to_xml()'s (which would turn <position> back into <general>).
    model = mujoco.MjSpec.from_string(xml).compile()
    assert model.nbody == 24 and model.njnt == 23 and model.nu == 18, (model.nbody, model.njnt, model.nu)
    xml = re.sub(r'meshdir="[^"]*"', 'meshdir="meshes"', xml, count=1)
    header = ("<!-- OpenAI Shadow Hand from gymnasium-robotics, re-rooted at the palm by ugt.assets.hand. "
              "See LICENSE.md for legal notices; LICENSE.md must be kept together with this file. -->\n")
    return header + xml


def _writable_dir(out_dir) -> Path:
    out = Path(out_dir)
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise UgtError(f"output path {out} is under the file {p}: pass a folder path (--out DIR)")
            break
    return out


def _copy_meshes(out: Path) -> None:
    (out / "meshes").mkdir(exist_ok=True)
    for f in _MESH_FILES:
        try:
            shutil.copyfile(_source_dir() / "stls" / "hand" / f, out / "meshes" / f)
        except OSError as exc:  # copyfile's error can name the source: the one to fix is the destination
            from ugt.io import named_os_error

            raise named_os_error(exc, out / "meshes" / f) from exc


def write_hand_mjcf(out_dir, *, visual_meshes: bool = True) -> Path:
    """Write the palm-rooted ``hand.xml`` (+ ``meshes/`` when ``visual_meshes``) into ``out_dir``; return its path.

    Load it with ``newton.ModelBuilder().add_mjcf(path, floating=True)`` or, with the coupling and
    indices, :func:`add_hand`.
    """
    out = _writable_dir(out_dir)
    xml = _hand_xml(visual_meshes)
    out.mkdir(parents=True, exist_ok=True)
    if visual_meshes:
        _copy_meshes(out)
    path = out / "hand.xml"
    from ugt.io import atomic_write_text

    atomic_write_text(path, xml)  # a full disk: an OSError naming hand.xml, and no torn file
    return path


# ---------------------------------------------------------------------------------------------- USD


def _qmul(a, b):
    """Quaternion product, wxyz."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _qconj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _qrot(q, v):
    return _qmul(_qmul(q, np.array([0.0, *v])), _qconj(q))[1:]


def _x_to(axis):
    """Shortest rotation (wxyz) taking +x onto ``axis``: USD revolute joints turn about a frame axis."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    c = float(a[0])
    if c < -1 + 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])  # 180 deg about z
    v = np.cross([1.0, 0.0, 0.0], a)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


def _gq(q):
    from pxr import Gf

    return Gf.Quatf(*(float(x) for x in q))


def _gv(v):
    from pxr import Gf

    return Gf.Vec3f(*(float(x) for x in v))


def _require_usd_schemas() -> None:
    # Newton's add_usd needs Newton's schema plugin, and the prims must be authored after it registers
    # (a stage opened before that does not see NewtonMimicAPI as applied).
    try:
        import newton_usd_schemas
    except ImportError as e:
        raise UgtError("newton-usd-schemas is not installed: `pip install newton-usd-schemas` "
                       "(Newton's USD importer needs it)") from e
    del newton_usd_schemas  # imported for its side effect: it registers Newton's schema plugin


def _write_usd(mjcf: Path, path: Path) -> dict:
    """Write ``hand.usda`` from the compiled palm-rooted MJCF; return counts for the report."""
    import mujoco

    _require_usd_schemas()
    from pxr import Sdf, UsdGeom, UsdPhysics, UsdShade

    m = mujoco.MjModel.from_xml_path(str(mjcf))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)  # body world poses at q = 0 (the free palm sits at the origin)
    name = lambda obj, i: mujoco.mj_id2name(m, obj, i)  # noqa: E731
    deg = 180.0 / np.pi
    spec = hand_spec()

    from ugt.assets.object_usd import new_stage

    stage, root = new_stage(path, "hand")
    UsdPhysics.ArticulationRootAPI.Apply(root.GetPrim())
    root.GetPrim().SetCustomDataByKey("source", "gymnasium-robotics OpenAI Shadow Hand, via ugt.assets.hand")

    # One physics material for all colliders (the MJCF's sliding friction).
    mat = UsdShade.Material.Define(stage, "/hand/PhysicsMaterial")
    mat_api = UsdPhysics.MaterialAPI.Apply(mat.GetPrim())
    mu = float(m.geom_friction[np.flatnonzero(m.geom_contype | m.geom_conaffinity)[0], 0])
    mat_api.CreateStaticFrictionAttr(mu)
    mat_api.CreateDynamicFrictionAttr(mu)

    # Bodies: flat under /hand, each at its world pose for q = 0, with the MJCF's inertial exactly.
    body_path = {}
    for b in range(1, m.nbody):
        bname = name(mujoco.mjtObj.mjOBJ_BODY, b)
        xf = UsdGeom.Xform.Define(stage, f"/hand/{bname}")
        xf.AddTranslateOp().Set(_gv(d.xpos[b]))
        xf.AddOrientOp().Set(_gq(d.xquat[b]))
        prim = xf.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        mass = UsdPhysics.MassAPI.Apply(prim)
        mass.CreateMassAttr(float(m.body_mass[b]))
        mass.CreateCenterOfMassAttr(_gv(m.body_ipos[b]))
        mass.CreateDiagonalInertiaAttr(_gv(m.body_inertia[b]))
        mass.CreatePrincipalAxesAttr(_gq(m.body_iquat[b]))
        body_path[b] = f"/hand/{bname}"

    # Primitive colliders (visual meshes are MJCF-only), in their body's frame.
    n_coll = 0
    for g in range(m.ngeom):
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        t, size = m.geom_type[g], m.geom_size[g]
        gpath = f"{body_path[m.geom_bodyid[g]]}/{name(mujoco.mjtObj.mjOBJ_GEOM, g)}"
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            geom = UsdGeom.Cube.Define(stage, gpath)
            geom.CreateSizeAttr(2.0)  # a unit half-extent cube, scaled to the MJCF half-sizes
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            geom = UsdGeom.Capsule.Define(stage, gpath)
            geom.CreateAxisAttr(UsdGeom.Tokens.z)
            geom.CreateRadiusAttr(float(size[0]))
            geom.CreateHeightAttr(2.0 * float(size[1]))  # USD height: the cylinder part; MJCF size[1]: its half
        elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
            geom = UsdGeom.Sphere.Define(stage, gpath)
            geom.CreateRadiusAttr(float(size[0]))
        else:  # the hand has none; fail loudly if a future source adds one
            raise UgtError(f"geom {gpath} has type {t}: only box, capsule and sphere colliders are converted")
        geom.AddTranslateOp().Set(_gv(m.geom_pos[g]))
        geom.AddOrientOp().Set(_gq(m.geom_quat[g]))
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            geom.AddScaleOp().Set(_gv(size))
        UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
        UsdShade.MaterialBindingAPI.Apply(geom.GetPrim()).Bind(
            mat, UsdShade.Tokens.weakerThanDescendants, "physics")
        n_coll += 1

    # Revolute joints. The USD joint turns about its frame's x axis, so both joint frames carry the
    # rotation x -> MJCF axis; body0's frame is the child's pose in the parent composed with it.
    act_of = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
    jpath = {}
    UsdGeom.Scope.Define(stage, "/hand/joints")
    for j in range(m.njnt):
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue  # the palm's free joint: add_usd(floating=True) makes it
        jname = name(mujoco.mjtObj.mjOBJ_JOINT, j)
        child = int(m.jnt_bodyid[j])
        parent = int(m.body_parentid[child])
        qa = _x_to(m.jnt_axis[j])
        joint = UsdPhysics.RevoluteJoint.Define(stage, f"/hand/joints/{jname}")
        joint.CreateBody0Rel().SetTargets([Sdf.Path(body_path[parent])])
        joint.CreateBody1Rel().SetTargets([Sdf.Path(body_path[child])])
        joint.CreateAxisAttr(UsdPhysics.Tokens.x)
        joint.CreateLocalPos0Attr(_gv(m.body_pos[child] + _qrot(m.body_quat[child], m.jnt_pos[j])))
        joint.CreateLocalRot0Attr(_gq(_qmul(m.body_quat[child], qa)))
        joint.CreateLocalPos1Attr(_gv(m.jnt_pos[j]))
        joint.CreateLocalRot1Attr(_gq(qa))
        joint.CreateLowerLimitAttr(float(m.jnt_range[j, 0] * deg))
        joint.CreateUpperLimitAttr(float(m.jnt_range[j, 1] * deg))
        prim = joint.GetPrim()
        prim.AddAppliedSchema("NewtonJointAPI")
        dof = int(m.jnt_dofadr[j])
        # Newton's joint attributes; damping is per degree in USD (Newton multiplies by 180/pi).
        prim.CreateAttribute("newton:armature", Sdf.ValueTypeNames.Float).Set(float(m.dof_armature[dof]))
        prim.CreateAttribute("newton:damping", Sdf.ValueTypeNames.Float).Set(float(m.dof_damping[dof] / deg))
        prim.CreateAttribute("newton:friction", Sdf.ValueTypeNames.Float).Set(float(m.dof_frictionloss[dof]))
        if j in act_of:
            a = act_of[j]
            drive = UsdPhysics.DriveAPI.Apply(prim, "angular")
            drive.CreateTypeAttr("force")
            drive.CreateStiffnessAttr(float(m.actuator_gainprm[a, 0] / deg))  # per degree, as USD wants
            drive.CreateDampingAttr(0.0)  # MJCF position actuators have kv = 0; joint damping is passive
            drive.CreateMaxForceAttr(float(m.actuator_forcerange[a, 1]))
            drive.CreateTargetPositionAttr(0.0)
        jpath[jname] = f"/hand/joints/{jname}"

    # Couplings: NewtonMimicAPI on the follower, follower = coef0 + coef1 * leader (coef0 in degrees).
    for follower, leader, coef, offset in spec.couplings:
        prim = stage.GetPrimAtPath(jpath[follower])
        prim.AddAppliedSchema("NewtonMimicAPI")
        prim.CreateRelationship("newton:mimicJoint").SetTargets([Sdf.Path(jpath[leader])])
        prim.CreateAttribute("newton:mimicCoef0", Sdf.ValueTypeNames.Float).Set(float(offset * deg))
        prim.CreateAttribute("newton:mimicCoef1", Sdf.ValueTypeNames.Float).Set(float(coef))

    stage.GetRootLayer().Save()
    return {"bodies": m.nbody - 1, "joints": len(jpath), "actuators": int(m.nu), "colliders": n_coll,
            "couplings": len(spec.couplings), "total_mass_kg": round(float(m.body_mass[1:].sum()), 6)}


# --------------------------------------------------------------------------------------- conversion


def convert_hand(out_dir, *, visual_meshes: bool = True) -> str:
    """Write ``hand.xml`` (+ ``meshes/``), ``hand.usda``, ``LICENSE.md`` and ``hand_report.json`` into ``out_dir``.

    Atomic: everything is written into a sibling temp folder that then replaces ``out_dir``, so a failed
    conversion leaves nothing half-written. An existing ``out_dir`` is replaced only if it is empty or an
    earlier conversion (it holds ``hand_report.json``). Returns a short human-readable report.
    """
    out = _writable_dir(out_dir).absolute()
    if out.exists() and any(out.iterdir()) and not (out / "hand_report.json").is_file():
        raise UgtError(f"{out} exists and is not a hand asset folder: pass a new or empty folder to --out")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        raise UgtError(f"cannot write under {out.parent} ({e.strerror}): pass a writable --out folder") from e
    try:
        mjcf = write_hand_mjcf(tmp, visual_meshes=visual_meshes)
        counts = _write_usd(mjcf, tmp / "hand.usda")
        shutil.copyfile(_source_dir() / "LICENSE.md", tmp / "LICENSE.md")
        spec = hand_spec()
        report = {
            "source": "gymnasium-robotics envs/assets/hand/robot.xml (OpenAI Shadow Hand), re-rooted at the palm",
            **counts,
            "body_names": [spec.palm, *sorted({*spec.keypoint_bodies} - {spec.palm})],
            "joint_names": list(spec.joint_names),
            "actuated": list(spec.actuated),
            "couplings": [f"{f} = {o} + {c} * {lead}" for f, lead, c, o in spec.couplings],
            "files": ["hand.xml", "hand.usda", "LICENSE.md", *(["meshes/"] if visual_meshes else [])],
        }
        (tmp / "hand_report.json").write_text(json.dumps(report, indent=2) + "\n")
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return (f"Shadow Hand -> {out}: {counts['bodies']} bodies, {counts['joints']} joints "
            f"({counts['actuators']} actuated, {counts['couplings']} coupled), {counts['colliders']} colliders, "
            f"{counts['total_mass_kg']} kg; files: {', '.join(report['files'])}, hand_report.json")


# ------------------------------------------------------------------------------------------- loader


@dataclass(frozen=True)
class HandIndices:
    """Where the hand sits in a ``newton.ModelBuilder`` (indices into that builder's arrays).

    Arrays follow ``hand_spec()`` order: ``joint``/``q``/``dof`` are the 22 finger joints, ``actuated_dof``
    the 18 action targets, ``coupled_dof`` (4, 2) the (follower, leader) dof pairs.
    """

    palm_body: int
    free_joint: int
    free_q_start: int          # 7 coordinates: position xyz, quaternion xyzw
    free_dof_start: int        # 6 velocities
    body: dict                 # body name -> body index
    joint: np.ndarray          # (22,)
    q: np.ndarray              # (22,) joint_q indices
    dof: np.ndarray            # (22,) joint_qd / dof indices
    actuated_dof: np.ndarray   # (18,)
    coupled_dof: np.ndarray    # (4, 2)
    lower: np.ndarray          # (22,) rad
    upper: np.ndarray
    fingertip_body: np.ndarray     # (5,)
    keypoint_body: np.ndarray      # (36,)
    keypoint_offset: np.ndarray    # (36, 3) in the body frame


def add_hand(builder, source: Literal["usd", "mjcf"], path, xform=None, *,
             enable_self_collisions: bool = False) -> HandIndices:
    """Add the hand to ``builder`` with a free palm (at ``xform``, default the origin); return its indices.

    Both sources give the same bodies, joints, limits, masses, drive gains (kp, force limits) and the
    J0 = J1 mimic couplings. ``enable_self_collisions=False`` filters all hand-hand contacts in the
    USD path; in the MJCF path Newton compiles the MJCF's contype/conaffinity (hand geoms do not collide
    with each other) and keeps its 19 explicit finger/thumb pairs.
    """
    path = Path(path)
    if source not in ("usd", "mjcf"):
        raise UgtError(f"hand source {source!r} is not 'usd' or 'mjcf'")
    if not path.is_file():
        raise UgtError(f"hand file {path} not found: run `ugt assets hand --out DIR` and pass DIR/hand.{'usda' if source == 'usd' else 'xml'}")
    body0, joint0, dof0 = builder.body_count, builder.joint_count, builder.joint_dof_count
    if source == "usd":
        _require_usd_schemas()
        builder.add_usd(str(path), xform=xform, floating=True, enable_self_collisions=enable_self_collisions)
    else:
        builder.add_mjcf(str(path), xform=xform, floating=True, enable_self_collisions=enable_self_collisions)
        _mjcf_force_limits(builder, dof0)
    spec = hand_spec()

    leaf = lambda label: label.rsplit("/", 1)[-1]  # noqa: E731  (MJCF labels are paths of names, USD prim paths)
    bodies = {leaf(builder.body_label[i]): i for i in range(body0, builder.body_count)}
    joints = {leaf(builder.joint_label[i]): i for i in range(joint0, builder.joint_count)}
    missing = [n for n in (spec.palm, *spec.keypoint_bodies, *spec.fingertips) if n not in bodies]
    missing += [n for n in spec.joint_names if n not in joints]
    if missing:
        raise UgtError(f"{path} lacks hand bodies/joints {sorted(set(missing))[:4]}: regenerate it with `ugt assets hand --out DIR`")
    if source == "mjcf":
        # add_mjcf turns the MJCF's joint equalities into the legacy constraint_mimic table, which only
        # SolverMuJoCo and SolverSteel read; the per-joint mimic (what add_usd makes) reaches every solver,
        # and those two skip a joint mimic whose follower already has a legacy one.
        for follower, leader, coef, offset in spec.couplings:
            builder.set_joint_mimic(joints[follower], joints[leader], coeffs=(offset, coef))
    free = next(i for i in range(joint0, builder.joint_count) if builder.joint_child[i] == bodies[spec.palm])
    jidx = np.array([joints[n] for n in spec.joint_names])
    dof_of = {n: builder.joint_qd_start[joints[n]] for n in spec.joint_names}
    return HandIndices(
        palm_body=bodies[spec.palm],
        free_joint=free,
        free_q_start=builder.joint_q_start[free],
        free_dof_start=builder.joint_qd_start[free],
        body=bodies,
        joint=jidx,
        q=np.array([builder.joint_q_start[j] for j in jidx]),
        dof=np.array([dof_of[n] for n in spec.joint_names]),
        actuated_dof=np.array([dof_of[n] for n in spec.actuated]),
        coupled_dof=np.array([[dof_of[f], dof_of[lead]] for f, lead, _, _ in spec.couplings]).reshape(-1, 2),
        lower=np.array(spec.joint_lower),
        upper=np.array(spec.joint_upper),
        fingertip_body=np.array([bodies[n] for n in spec.fingertips]),
        keypoint_body=np.array([bodies[n] for n in spec.keypoint_bodies]),
        keypoint_offset=np.array(spec.keypoint_offsets, dtype=np.float64),
    )


def _mjcf_force_limits(builder, dof0: int) -> None:
    """Copy the MJCF actuators' forcerange into ``joint_effort_limit`` (USD drives carry it as maxForce).

    add_mjcf leaves it in ``mujoco:actuator_forcerange``, which only SolverMuJoCo reads.
    """
    trn = builder.custom_attributes.get("mujoco:actuator_trnid")
    rng = builder.custom_attributes.get("mujoco:actuator_forcerange")
    if trn is None or rng is None:
        return
    items = lambda v: v.items() if isinstance(v, dict) else enumerate(v)  # noqa: E731
    ranges = dict(items(rng.values))
    for a, t in items(trn.values):
        dof = int(t[0])  # joint-transmission actuators store the target dof here
        if dof >= dof0 and a in ranges:
            builder.joint_effort_limit[dof] = float(ranges[a][1])


def keypoints_world(body_q: np.ndarray, idx: HandIndices) -> np.ndarray:
    """The 36 hand points in world frame (36, 3) from ``state.body_q`` as numpy (n_bodies, 7; p xyz, q xyzw)."""
    bq = np.asarray(body_q, dtype=np.float64)[idx.keypoint_body]
    p, q = bq[:, :3], bq[:, 3:]
    v = idx.keypoint_offset
    # Rotate v by unit quaternion q (xyzw): v + 2 w (u x v) + 2 u x (u x v).
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(u, v)
    return p + v + w * t + np.cross(u, t)
