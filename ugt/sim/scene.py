"""The grasp scene on Newton + SolverMuJoCo (MuJoCo Warp): W worlds of table + Shadow Hand + one object.

Public API
----------
* :class:`ObjectAsset` - one object: convex pieces (vertices, faces) in its COM frame (+ optional mass,
  inertia, USD path). Independent of the library's file format; :meth:`ObjectAsset.box` /
  :meth:`ObjectAsset.cylinder` / :meth:`ObjectAsset.from_trimesh` make test objects.
* :class:`SceneConfig` - every physics setting below, validated (a ``sim`` config section in waiting).
* :func:`build_scene` ``(objects, world_objects, cfg, device) -> Scene``.
* :class:`Scene` - ``apply_actions``, ``step``, ``reset_worlds``, ``flags``, ``bad_actions``, and views
  of palm/object/finger state; :func:`save_rollout_usd` writes a rollout with Newton's ``ViewerUSD``.

Physics choices (measured on the CPU, MuJoCo Warp, W = 2-8; tools/bench_physics.py for the GPU)
---------------------------------------------------------------------------------------------
* **Worlds.** One :class:`newton.ModelBuilder` world per environment. Each object gets a template builder
  (hand + table + object) and consecutive worlds with the same object are added with one
  ``replicate`` call (batched, much faster than per-world ``add_world``). Different objects in different
  worlds are supported by SolverMuJoCo's heterogeneous-geom path (1.8 and 1.9) (per-world mesh assets, padded
  geoms where piece counts differ).
* **Control step** dt = 1/60 s, 2 substeps of 1/120 s (reference). Stable with the settings below:
  random full-range actions (wrist wrench included) for 200 steps on 4 worlds: no NaN.
* **Integrator implicitfast**, Newton solver, **elliptic cone**, impratio 10: elliptic cones with a high
  impratio make friction stiffer (less creep of a held object) at no stability cost here.
* **Hand gravity compensated** (MuJoCo ``gravcomp = 1`` on all 23 hand bodies) - the reference disables
  gravity on the hand; gravity stays on for the object. Measured: palm drift over 2 s with zero action = 0.
* **Palm mass 4 kg** (reference) with the inertia scaled by the same factor.
* **Palm damping as a rate.** Isaac Gym's linear/angular damping 100 is a mass-independent velocity decay
  (dv/dt = -100 v). The MuJoCo free-joint equivalent is dof damping D = 100 * m_hand (N s/m) and
  D = 100 * I_hand (N m s/rad), I_hand = mean principal composite inertia of the hand about the palm.
  With the reference's scales (force = a * 833 N, torque = a * 1.67 N m) the palm then has the
  reference's terminal speed F / (100 m) ~ 1.9 m/s at |a| = 1 and time constant 10 ms; measured
  0.59 m/s at a_z = 0.3 (0.58 predicted). implicitfast integrates this damping implicitly, so the
  large value is stable at 1/120 s.
* **Finger armature 0.005** (the stability lead; gymnasium's MJCF applies 0.001, which with random
  targets at 1/120 s was the reference's blow-up cause). Joint damping 0.1 and frictionloss from the MJCF.
* **Finger kp x4** (MJCF kp = 1; force ranges 0.72-2.37 N m kept from the MJCF, applied by MuJoCo):
  more grip at small tracking errors; see ``finger_kp_scale`` for the measurement.
* **Contacts**: MuJoCo Warp's own collision (``use_mujoco_contacts=True``); objects are convex hulls
  (``add_shape_convex_hull``), the table a static box, friction 1 everywhere (hand geoms keep the MJCF's
  ``1 0.005 0.0001``). ``multiccd`` on (boxes rest flat: 0.1 mm deep, not tilted on one point 2.4 mm
  deep) and shape gap 0 (Newton's default 0.1 m made ~53 inactive contacts per world). Measured contact
  counts: 2-5 per world at rest, <= 14 per world while grasping (the scripted box and cylinder grasps:
  <= 81 constraint rows per world, docs/results/logs/scripted_grasp_rewards_cpu.log). nconmax 96 per world keeps a wide margin and njmax 480 rows covers a
  full nconmax (see ``njmax``). On an H100 (docs/results/bench_env.json) nconmax 96 / njmax 400 stepped
  4,096 worlds 15% faster than 400 / 1200 (546K vs 476K physics steps/s) with no NaN; reference.md's nconmax >= 400 came from the
  0.1 m gap. Overflowing worlds are counted every step (``overflow``, env log ``/overflow_worlds``), and the
  worlds whose solve stopped at its iteration cap apart from them (``/solver_capped_worlds``).

Differences from reference.md: palm damping is expressed as a MuJoCo dof damping (above); the finger
J0-J1 coupling is a mimic equality (see ugt.assets.hand) rather than PhysX fixed tendons; contacts are
MuJoCo's soft contacts (objects rest ~2 mm inside the table at the default solref).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import numpy as np
from pydantic import Field

from ugt.config import StrictModel

# mujoco_warp.OverflowType.ITERATIONS | LS_ITERATIONS: the per-world overflow bits of a solve stopped at its cap
# (scene.iterations, ls_iterations), not a capacity overflow (tests/test_scene.py checks the values)
SOLVER_CAP_BITS = 512 | 1024

# --------------------------------------------------------------------------------------------- config


class SceneConfig(StrictModel):
    """Physics and scene settings of the grasp environment (all SI units)."""

    dt: float = Field(1.0 / 60.0, gt=0)  # control step [s]
    substeps: int = Field(2, ge=1, le=32)
    table_top: float = 0.6
    table_size: tuple[float, float, float] = (1.0, 1.0, 0.6)
    # A ground plane at z = 0 under the table, as the reference's Isaac Gym scene has: an object pushed or flung
    # off the table lands and its episode goes on (the paper resets on time-out only), scored by the goal
    # distance it now has. Without it such an object fell out of the workspace into a guard reset, which PPO
    # bootstraps through, so losing it cost a teacher nothing it could see. (Session 17's box, sphere and cone
    # teachers lost 10-21 of 100 evaluation episodes to the workspace guard; which way out was not recorded.)
    ground: bool = True
    friction: float = Field(1.0, ge=0)
    object_density: float = Field(500.0, gt=0)
    palm_mass: float = Field(4.0, gt=0)
    # Velocity decay rate [1/s] of the palm (Isaac Gym's linear/angular damping); see the module docstring.
    palm_damping_rate: float = Field(100.0, ge=0)
    finger_armature: float = Field(0.005, ge=0)
    # x MJCF kp (=1). Free motion is force-limited either way (FFJ2 0 -> 1.2 rad: 90% at 0.20 s with x1,
    # 0.18 s with x4, which overshoots to 1.34 at 0.25 s); what x4 buys is grip: a finger blocked 0.22 rad
    # short of its target already presses with the full MJCF force range (0.9 N m) instead of 0.22 N m.
    finger_kp_scale: float = Field(4.0, gt=0)
    # x the MJCF actuator forcerange (0.7-2.4 N m), the most any finger drive presses with however far it is
    # from its target. 1 is the MJCF's. It bounds the grip: tools/low_object_grasp.py --finger-force-scale
    # measures what larger limits lift: of 675 scripted grasps on the 824 g box_000, 0 / 3 / 3 hold it at the goal
    # at 1 / 2 / 3 (docs/results/logs/finger_force_grasp_cpu.log). 2 since session 33: 16 teachers trained with it
    # reached >= 80% on 14 objects, against 11 and 13 at 1 (sessions 28, 25), the frustum and the convex hull among
    # them (docs/results/logs/teacher_curves_s33_vs_s28_s25.log; one seed each).
    finger_force_scale: float = Field(2.0, gt=0)
    finger_kd: float = Field(0.0, ge=0)  # extra actuator damping on top of the MJCF's joint damping 0.1
    gravity_compensation: bool = True  # hand bodies float (the reference disables gravity on the hand)
    force_scale: float = Field(1.0 / 60.0 * 0.5e5, ge=0)  # N per unit action (reference: dt * 0.5e5)
    torque_scale: float = Field(1.0 / 60.0 * 0.1e3, ge=0)  # N m per unit action (reference: dt * 0.1e3)
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    # Constraint Jacobian layout. MuJoCo Warp's "auto" takes sparse above 32 dofs, and this scene has 34 (palm 6,
    # fingers 22, object 6): random-action steps spend most of their time in the solver, so bench_env measures
    # "dense" beside it.
    jacobian: Literal["auto", "dense", "sparse"] = "auto"
    impratio: float = Field(10.0, ge=1)
    # The solver's caps. On the GPU every world pays the slowest world's iteration count (below): uncapped (MuJoCo's
    # 100 / 50) random-action steps looped 11.6-14 times where the typical world needed 1.8-2.5. 6 / 3 since session
    # 34: 947-950K env-steps/s at 16,384 worlds against 746-749K (1.27x, bench_env runs 6 and 7), 1.4-8.1% of
    # world-steps stopping at the cap, the scripted grasps holding the box and cylinder
    # (logs/solver_iterations_force2_cpu.log), and 16 teachers trained under it reaching >= 80% on 14, as uncapped
    # ones did (mean 86.4% against 90.2%: the convex hull 13% against 73%; logs/teacher_curves_s34cap_vs_s33.log;
    # one seed each). iterations=100 ls_iterations=50 gives the uncapped solve back.
    iterations: int = Field(6, ge=1)
    ls_iterations: int = Field(3, ge=1)
    # The solver's early-termination tolerances (None: Newton's 1e-6 and 0.01). On the GPU MuJoCo Warp repeats its
    # iteration until the slowest world has converged (capture_while), so every world pays the worst world's count:
    # a looser tolerance or a lower cap bounds that count (bench_env records it as solver_loop).
    tolerance: float | None = Field(None, gt=0)
    ls_tolerance: float | None = Field(None, gt=0)
    # Per world; see the module docstring for the measurement behind these sizes.
    nconmax: int = Field(96, ge=16)
    # Rows: an elliptic contact takes condim rows (the fingertips have condim 4), plus joint limits, the mimic
    # equalities and tendon limits. 400 overflowed in the H100 lease of session 4 ("nefc overflow") once
    # trained teachers pressed the hand onto object and table: a full nconmax of fingertip contacts alone is
    # 96 x 4 = 384 rows. 480 covers nconmax x 4 + every joint, equality and tendon row of the hand (tested).
    njmax: int = Field(480, ge=64)
    # Newton's default shape gap (0.1 m) makes MuJoCo report every geom pair within 10 cm as an inactive
    # contact (53 per world with the hand hovering, all dist > 0); 0 keeps only contacts the solver uses.
    contact_gap: float = Field(0.0, ge=0)
    # MuJoCo's convex-convex collision returns one point per geom pair; a box then rests on one point
    # (tilted, 2.4 mm deep). multiccd gives up to 4 points per pair: flat faces rest and grip flat.
    multiccd: bool = True
    # Convex collision (GJK/EPA, MuJoCo's ccd_iterations and ccd_tolerance; None: MuJoCo's 35 and 1e-6). Under
    # a grasping teacher the convex-collision kernel is most of a step (bench_env_policy.json): these bound it.
    ccd_iterations: int | None = Field(None, ge=1)
    ccd_tolerance: float | None = Field(None, gt=0)
    # Guard: a world is flagged when a body is non-finite, the palm/object is faster than these [m/s],
    # or either leaves |x|,|y| < max_dist, 0 < z < table_top + 2 max_dist.
    max_palm_speed: float = Field(20.0, gt=0)
    max_obj_speed: float = Field(20.0, gt=0)
    max_dist: float = Field(1.0, gt=0)
    # Read MuJoCo's actuator forces and parent-joint wrenches on the last substep (joint-force and
    # fingertip force/torque observations); off saves a little time when nothing reads them.
    record_forces: bool = True
    hand_path: str | None = None  # hand.xml or hand.usda from `ugt assets hand`; None: convert the MJCF here
    hand_start_pos: tuple[float, float, float] | None = None  # None: hand_spec().start_pos
    hand_start_quat_xyzw: tuple[float, float, float, float] | None = None


def constraint_rows_needed(mjw_model, cfg: SceneConfig) -> int:
    """Constraint rows per world that a full contact buffer can need: nconmax contacts of the largest condim
    (elliptic cone: condim rows; pyramidal: 2 (condim - 1)) plus every joint, equality and tendon row."""
    condim = int(mjw_model.geom_condim.numpy().max())
    per_contact = condim if cfg.cone == "elliptic" else 2 * (condim - 1)
    return cfg.nconmax * per_contact + int(mjw_model.njnt) + int(mjw_model.neq) + int(mjw_model.ntendon)


# --------------------------------------------------------------------------------------------- objects


@dataclass
class ObjectAsset:
    """One graspable object: convex pieces in the object frame, whose origin is the centre of mass.

    ``mass``/``inertia`` (3x3 about the COM, object frame) override the density-derived values when given.
    """

    id: str
    pieces: list[tuple[np.ndarray, np.ndarray]]  # (vertices [n,3] float, faces [m,3] int)
    mass: float | None = None
    inertia: np.ndarray | None = None
    usd_path: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def half_height(self) -> float:
        """Half the z-extent of the object in its own frame (for resting it upright on the table)."""
        zs = np.concatenate([np.asarray(v)[:, 2] for v, _ in self.pieces])
        return float(-zs.min())

    @classmethod
    def from_trimesh(cls, id: str, meshes, recenter: bool = True) -> "ObjectAsset":
        """From one or several trimesh meshes (the pieces); shifts them so the origin is the union's COM."""
        meshes = list(meshes) if isinstance(meshes, (list, tuple)) else [meshes]
        com = np.zeros(3)
        if recenter:
            vols = np.array([abs(m.volume) for m in meshes])
            com = (np.array([m.center_mass for m in meshes]) * vols[:, None]).sum(0) / vols.sum()
        pieces = [(np.asarray(m.vertices, np.float64) - com, np.asarray(m.faces, np.int32)) for m in meshes]
        return cls(id=id, pieces=pieces)

    @classmethod
    def box(cls, size: float | Sequence[float] = 0.06, id: str = "box") -> "ObjectAsset":
        import trimesh

        ext = (size,) * 3 if np.isscalar(size) else tuple(size)
        return cls.from_trimesh(id, trimesh.creation.box(ext))

    @classmethod
    def cylinder(cls, radius: float = 0.03, height: float = 0.08, id: str = "cylinder", sections: int = 24) -> "ObjectAsset":
        import trimesh

        return cls.from_trimesh(id, trimesh.creation.cylinder(radius=radius, height=height, sections=sections))


def resting_pose(obj: ObjectAsset, table_top: float = 0.6) -> np.ndarray:
    """Upright pose [7] (pos, quat xyzw) of ``obj`` standing on the table at the origin."""
    return np.array([0.0, 0.0, table_top + obj.half_height, 0.0, 0.0, 0.0, 1.0], np.float32)


# --------------------------------------------------------------------------------------------- building


def _hand_builder(cfg: SceneConfig):
    """The hand as a one-world template builder (SolverMuJoCo attributes registered), and its spec."""
    import newton
    import warp as wp

    from ugt.assets import hand as hand_mod

    spec = hand_mod.hand_spec()
    pos = cfg.hand_start_pos or spec.start_pos
    quat = cfg.hand_start_quat_xyzw or spec.start_quat_xyzw
    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    xform = wp.transform(wp.vec3(*pos), wp.quat(*quat))
    if cfg.hand_path:
        source, path = ("usd" if cfg.hand_path.endswith((".usd", ".usda", ".usdc")) else "mjcf"), cfg.hand_path
    else:
        source, path = "mjcf", _default_hand_mjcf()
    hand_mod.add_hand(b, source, path, xform)
    return b, spec, np.array([*pos, *quat], np.float32)


@functools.lru_cache(maxsize=1)
def _default_hand_mjcf() -> str:
    """The palm-rooted MJCF written once per process (colliders only: the physics needs no visual meshes)."""
    import tempfile

    from ugt.assets.hand import write_hand_mjcf

    return str(write_hand_mjcf(Path(tempfile.mkdtemp(prefix="ugt_hand_")), visual_meshes=False))


def _object_shape_cfg(cfg: SceneConfig, density: float):
    import newton

    return newton.ModelBuilder.ShapeConfig(mu=cfg.friction, density=density)


def _pad_piece(obj: ObjectAsset, size: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """A 1 mm tetrahedron at the centroid of the object's first convex piece: inside the object, so it
    never touches anything. SolverMuJoCo rejects worlds with differing mesh-geom counts once the hand
    brings explicit contact pairs, so every world's object is padded to the same number of pieces."""
    c = np.asarray(obj.pieces[0][0], np.float64).mean(axis=0)
    v = c + size * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64)
    return v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)


def _world_template(hand_b, obj: ObjectAsset, cfg: SceneConfig, pieces: int | None = None):
    """hand + table + obj in one builder (one world's content), obj padded to ``pieces`` convex pieces."""
    import newton
    import warp as wp

    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    b.add_builder(hand_b)
    hx, hy, hz = (s / 2 for s in cfg.table_size)
    b.add_shape_box(-1, xform=wp.transform(wp.vec3(0.0, 0.0, cfg.table_top - hz), wp.quat_identity()),
                    hx=hx, hy=hy, hz=hz, cfg=_object_shape_cfg(cfg, 0.0), label="table")
    if cfg.ground:
        b.add_ground_plane(cfg=_object_shape_cfg(cfg, 0.0), label="ground")
    pose = resting_pose(obj, cfg.table_top)
    given = obj.mass is not None and obj.inertia is not None
    body = b.add_body(
        xform=wp.transform(wp.vec3(*pose[:3]), wp.quat(*pose[3:])),
        mass=float(obj.mass) if given else 0.0,
        inertia=wp.mat33(*np.asarray(obj.inertia, np.float32).ravel()) if given else None,
        com=wp.vec3(0.0, 0.0, 0.0) if given else None,
        lock_inertia=given,
        label=f"object_{obj.id}",
    )
    scfg = _object_shape_cfg(cfg, 0.0 if given else cfg.object_density)
    padded = list(obj.pieces) + [_pad_piece(obj)] * max(0, (pieces or 0) - len(obj.pieces))
    for i, (v, f) in enumerate(padded):
        mesh = newton.Mesh(np.asarray(v, np.float32), np.asarray(f, np.int32).ravel())
        b.add_shape_convex_hull(body, mesh=mesh, cfg=scfg, label=f"object_{obj.id}_piece{i}")
    return b


def _runs(ids: np.ndarray):
    """Consecutive runs (value, count) of an int array."""
    out = []
    start = 0
    for i in range(1, len(ids) + 1):
        if i == len(ids) or ids[i] != ids[start]:
            out.append((int(ids[start]), i - start))
            start = i
    return out


def build_scene(objects: Sequence[ObjectAsset], world_objects, cfg: SceneConfig | None = None, device=None) -> "Scene":
    """One Newton model with ``len(world_objects)`` worlds; world w holds ``objects[world_objects[w]]``."""
    import newton
    import warp as wp

    cfg = cfg or SceneConfig()
    world_objects = np.asarray(world_objects, np.int64).ravel()
    if world_objects.size == 0:
        raise ValueError("world_objects is empty: pass at least one world")
    if world_objects.min() < 0 or world_objects.max() >= len(objects):
        raise ValueError(f"world_objects must index objects[0..{len(objects) - 1}]")
    device = wp.get_device(device)
    hand_b, spec, hand_pose = _hand_builder(cfg)
    templates: dict[int, Any] = {}
    b = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(b)
    pieces = max(len(objects[k].pieces) for k in set(world_objects.tolist()))
    for k, n in _runs(world_objects):
        if k not in templates:
            templates[k] = _world_template(hand_b, objects[k], cfg, pieces)
        b.replicate(templates[k], n)
    model = b.finalize(device=device)
    return Scene(model, cfg, spec, hand_pose, [objects[k] for k in world_objects], world_objects)


# --------------------------------------------------------------------------------------------- scene


class Scene:
    """W grasp worlds and their solver; all per-world arrays are Warp arrays on ``device``."""

    def __init__(self, model, cfg: SceneConfig, spec, hand_pose: np.ndarray, world_assets, world_objects):
        import newton
        import warp as wp

        self.model = model
        self.cfg = cfg
        self.spec = spec
        self.device = model.device
        self.world_objects = world_objects
        W = self.num_worlds = model.world_count
        self.dt = cfg.dt
        self.sub_dt = cfg.dt / cfg.substeps

        # ---- layout: every world is hand (23 bodies, 1 free + 22 hinge joints) then the object (1 free body)
        nb = model.body_count // W
        assert nb * W == model.body_count, "worlds differ in body count"
        self.bodies_per_world = nb
        labels = list(model.body_label)
        joint_labels = list(model.joint_label)
        jq_start = model.joint_q_start.numpy()
        jqd_start = model.joint_qd_start.numpy()
        jw = model.joint_world.numpy()
        bw = model.body_world.numpy()
        tail = lambda s: s.rsplit("/", 1)[-1]  # noqa: E731
        body_of = {}
        for i, s in enumerate(labels):
            body_of.setdefault((int(bw[i]), tail(s)), i)
        joint_of = {}
        for j, s in enumerate(joint_labels):
            joint_of.setdefault((int(jw[j]), tail(s)), j)
        self.body_names = [tail(s) for s in labels[:nb]]
        palm = [body_of[(w, spec.palm)] for w in range(W)]
        obj = [w * nb + nb - 1 for w in range(W)]
        jb = model.joint_child.numpy()
        obj_joint = {int(jb_w): j for j, jb_w in enumerate(jb)}
        hand_joint = [obj_joint[p] for p in palm]
        o_joint = [obj_joint[o] for o in obj]
        fingers = [[joint_of[(w, n)] for n in spec.joint_names] for w in range(W)]
        act = [[joint_of[(w, n)] for n in spec.actuated] for w in range(W)]
        self.finger_coord = np.array([[jq_start[j] for j in row] for row in fingers], np.int32)  # [W,22]
        self.finger_dof = np.array([[jqd_start[j] for j in row] for row in fingers], np.int32)
        self.tip_body = np.array([[body_of[(w, n)] for n in spec.fingertips] for w in range(W)], np.int32)
        self.first_body = np.arange(W, dtype=np.int32) * nb
        i32 = lambda a: wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=self.device)  # noqa: E731
        self.palm_body = i32(palm)
        self.obj_body = i32(obj)
        self._first_body = i32(self.first_body)
        self._hand_coord = i32([jq_start[j] for j in hand_joint])
        self._hand_dof = i32([jqd_start[j] for j in hand_joint])
        self._obj_coord = i32([jq_start[j] for j in o_joint])
        self._obj_dof = i32([jqd_start[j] for j in o_joint])
        self.hand_dofs = 6 + 22
        assert np.all(np.asarray([jq_start[j] for j in o_joint]) - np.asarray([jq_start[j] for j in hand_joint]) == 29)
        act_coord = np.array([[jq_start[j] for j in row] for row in act], np.int32)
        act_dof = np.array([[jqd_start[j] for j in row] for row in act], np.int32)
        self._target_coord = wp.array(act_coord, dtype=wp.int32, device=self.device)
        lo = model.joint_limit_lower.numpy()[act_dof[0]]
        hi = model.joint_limit_upper.numpy()[act_dof[0]]
        self.target_lo = wp.array(lo.astype(np.float32), device=self.device)
        self.target_hi = wp.array(hi.astype(np.float32), device=self.device)
        self.finger_lo = model.joint_limit_lower.numpy()[self.finger_dof[0]].astype(np.float32)
        self.finger_hi = model.joint_limit_upper.numpy()[self.finger_dof[0]].astype(np.float32)

        # hand start coordinates: palm pose + fingers at 0 (reference), as the model was built
        jq0 = model.joint_q.numpy()
        self.hand_start_q = jq0[jq_start[hand_joint[0]]: jq_start[hand_joint[0]] + 29].astype(np.float32)
        self._hand_q = wp.array(self.hand_start_q, device=self.device)
        self.initial_object_pose = np.stack([jq0[jq_start[j]: jq_start[j] + 7] for j in o_joint]).astype(np.float32)
        self._target_start = wp.array(np.tile(self.hand_start_q[7:][self._act_in_fingers(spec)], (W, 1)),
                                      dtype=wp.float32, device=self.device)

        self._tune_hand(act_dof, hand_joint, palm, nb, jqd_start)
        model.shape_gap.fill_(cfg.contact_gap)
        self.solver = newton.solvers.SolverMuJoCo(
            model,
            solver="newton",
            integrator=cfg.integrator,
            cone=cfg.cone,
            jacobian=cfg.jacobian,
            impratio=cfg.impratio,
            iterations=cfg.iterations,
            ls_iterations=cfg.ls_iterations,
            tolerance=cfg.tolerance,
            ls_tolerance=cfg.ls_tolerance,
            njmax=cfg.njmax,
            nconmax=cfg.nconmax,
            enable_multiccd=cfg.multiccd,
            ccd_iterations=cfg.ccd_iterations,
            ccd_tolerance=cfg.ccd_tolerance,
        )
        # A solve stopped at scene.iterations / ls_iterations sets these overflow bits; MuJoCo Warp would also
        # printf from every such world on every substep, which at a deliberate cap floods the log and slows the
        # step. The env counts those worlds instead (/solver_capped_worlds) and keeps them out of /overflow_worlds.
        self.solver.mjw_model.opt.warn_overflow = int(self.solver.mjw_model.opt.warn_overflow) & ~SOLVER_CAP_BITS
        need = constraint_rows_needed(self.solver.mjw_model, cfg)
        if cfg.njmax < need:  # rows dropped once contacts fill up: the physics goes wrong before any NaN shows
            import warnings

            warnings.warn(f"scene.njmax {cfg.njmax} < {need} constraint rows that nconmax {cfg.nconmax} contacts can "
                          f"need with cone={cfg.cone}; raise scene.njmax to {need}", stacklevel=2)
        K = self.solver.ObservableKind
        kinds = {K.OVERFLOW} | ({K.QFRC_ACTUATOR, K.BODY_PARENT_F} if cfg.record_forces else set())
        # overflow: per-world bitmask of capacity overflows (contacts dropped, constraint rows exceeded)
        self.observables = self.solver.observables(kinds)
        self.state_0 = model.state()
        self.state_1 = model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
        self.state_0.body_f.zero_()
        self.state_1.body_f.zero_()

        self.actions = wp.zeros((W, 24), dtype=wp.float32, device=self.device)  # sanitised, last applied
        self._actions_in = wp.zeros((W, 24), dtype=wp.float32, device=self.device)
        self.bad_actions = wp.zeros(W, dtype=wp.int32, device=self.device)  # per world, last call
        self.flags = wp.zeros(W, dtype=wp.int32, device=self.device)
        self._reset_mask = wp.zeros(W, dtype=wp.int32, device=self.device)
        self._obj_pose = wp.array(self.initial_object_pose, dtype=wp.float32, device=self.device)
        self._solver_mask = wp.zeros(W + 1, dtype=wp.bool, device=self.device)
        self._art_mask = wp.zeros(model.articulation_count, dtype=wp.bool, device=self.device)
        self._graph = None
        self.use_graph = self.device.is_cuda
        self.steps = 0

    # ---- setup helpers

    def _act_in_fingers(self, spec) -> np.ndarray:
        return np.array([spec.joint_names.index(n) for n in spec.actuated])

    def _tune_hand(self, act_dof, hand_joint, palm, nb, jqd_start):
        """Palm mass/damping, finger armature/kp, gravity compensation: written into the model arrays."""
        m, cfg = self.model, self.cfg
        W = self.num_worlds
        mass = m.body_mass.numpy()
        inertia = m.body_inertia.numpy()
        p = np.asarray(palm)
        scale = cfg.palm_mass / mass[p]
        mass[p] = cfg.palm_mass
        inertia[p] *= scale[:, None, None]
        m.body_mass.assign(mass)
        m.body_inv_mass.assign(np.where(mass > 0, 1.0 / np.maximum(mass, 1e-12), 0.0).astype(np.float32))
        m.body_inertia.assign(inertia)
        inv = np.zeros_like(inertia)
        nz = mass > 0
        inv[nz] = np.linalg.inv(inertia[nz])
        m.body_inv_inertia.assign(inv)

        # composite hand inertia about the palm origin, world 0, start pose (fingers straight)
        import newton

        st = m.state()
        newton.eval_fk(m, m.joint_q, m.joint_qd, st)
        bq = st.body_q.numpy()[:nb - 1]
        com_local = m.body_com.numpy()[:nb - 1]
        m_h = mass[:nb - 1]
        I = np.zeros((3, 3))
        origin = bq[0, :3]
        for i in range(nb - 1):
            R = _quat_to_mat(bq[i, 3:])
            c = bq[i, :3] + R @ com_local[i] - origin
            I += R @ inertia[i] @ R.T + m_h[i] * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        self.hand_mass = float(m_h.sum())
        self.hand_inertia = float(np.linalg.eigvalsh(I).mean())

        damp = m.joint_damping.numpy()
        arm = m.joint_armature.numpy()
        ke = m.joint_target_ke.numpy()
        kd = m.joint_target_kd.numpy()
        effort = m.joint_effort_limit.numpy()  # SolverMuJoCo makes each drive's forcerange from it
        for w in range(W):
            d0 = jqd_start[hand_joint[w]]
            damp[d0:d0 + 3] = cfg.palm_damping_rate * self.hand_mass
            damp[d0 + 3:d0 + 6] = cfg.palm_damping_rate * self.hand_inertia
        arm[self.finger_dof.ravel()] = cfg.finger_armature
        ke[act_dof.ravel()] *= cfg.finger_kp_scale
        kd[act_dof.ravel()] += cfg.finger_kd
        effort[act_dof.ravel()] *= cfg.finger_force_scale
        m.joint_damping.assign(damp)
        m.joint_armature.assign(arm)
        m.joint_target_ke.assign(ke)
        m.joint_target_kd.assign(kd)
        m.joint_effort_limit.assign(effort)
        # A hand from the MJCF brings its drives' forcerange as MuJoCo actuator attributes, which SolverMuJoCo
        # takes instead of joint_effort_limit (from USD it has only the latter): scale both. Every actuator of
        # the scene is a finger drive.
        fr = getattr(getattr(m, "mujoco", None), "actuator_forcerange", None)
        if fr is not None:
            fr.assign(fr.numpy() * cfg.finger_force_scale)
        if cfg.gravity_compensation:
            gc = m.mujoco.gravcomp.numpy()
            for w in range(W):
                gc[w * nb: w * nb + nb - 1] = 1.0
            m.mujoco.gravcomp.assign(gc)
        self.palm_damping = (cfg.palm_damping_rate * self.hand_mass, cfg.palm_damping_rate * self.hand_inertia)

    # ---- stepping

    def _as_warp(self, actions):
        import warp as wp

        if isinstance(actions, wp.array):
            return actions
        try:
            import torch

            if isinstance(actions, torch.Tensor):
                return wp.from_torch(actions.detach().to(dtype=torch.float32).contiguous())
        except ImportError:  # pragma: no cover
            pass
        return wp.array(np.asarray(actions, np.float32), dtype=wp.float32, device=self.device)

    def set_actions(self, actions) -> None:
        """Copy actions [W,24] (torch, warp or numpy) into the input buffer; step() applies them."""
        import warp as wp

        a = self._as_warp(actions)
        if a.shape != (self.num_worlds, 24):
            raise ValueError(f"actions must have shape ({self.num_worlds}, 24), got {a.shape}")
        wp.copy(self._actions_in, a.to(self.device) if a.device != self.device else a)

    def apply_actions(self, actions=None) -> None:
        """Sanitise (count bad entries into ``bad_actions``) and write the palm wrench + finger targets."""
        import warp as wp

        from ugt.sim import physics as K

        if actions is not None:
            self.set_actions(actions)
        W = self.num_worlds
        wp.launch(K.sanitize_actions, dim=W, inputs=[self._actions_in], outputs=[self.actions, self.bad_actions],
                  device=self.device)
        wp.launch(K.apply_actions, dim=W,
                  inputs=[self.actions, self.palm_body, self._target_coord, self.target_lo, self.target_hi,
                          float(self.cfg.force_scale), float(self.cfg.torque_scale)],
                  outputs=[self.state_0.body_f, self.state_1.body_f, self.control.joint_target_q], device=self.device)

    def _simulate(self) -> None:
        import warp as wp

        from ugt.sim import physics as K

        self.apply_actions()
        last = self.cfg.substeps - 1
        for i in range(self.cfg.substeps):
            self.solver.step(self.state_0, self.state_1, self.control, None, self.sub_dt,
                             observables=self.observables if i == last else None)
            self.state_0, self.state_1 = self.state_1, self.state_0
        if self.cfg.substeps % 2:
            # keep state_0 the same object after every step (CUDA graphs bind array pointers)
            self.state_1.assign(self.state_0)
            self.state_0, self.state_1 = self.state_1, self.state_0
        c = self.cfg
        wp.launch(K.guard_worlds, dim=self.num_worlds,
                  inputs=[self.state_0.body_q, self.state_0.body_qd, self._first_body, self.bodies_per_world,
                          self.palm_body, self.obj_body, float(c.max_palm_speed), float(c.max_obj_speed),
                          float(c.max_dist)],
                  outputs=[self.flags], device=self.device)

    def step(self, actions=None) -> None:
        """One control step: sanitise + apply ``actions`` (or the buffered ones), ``substeps`` solver steps, guard.

        On CUDA the step is captured once into a CUDA graph and replayed (an odd substep count is made
        graph-safe by copying the final state back into the first state's arrays).
        """
        import warp as wp

        if actions is not None:
            self.set_actions(actions)
        if self.use_graph and self._graph is None and self.steps >= 1:
            # the first step ran eagerly (kernel loading); capture from the second on, once the device is idle
            # (the env no longer waits for the host each step, so the caller's work may still be queued)
            wp.synchronize_device(self.device)
            with wp.ScopedCapture(device=self.device) as cap:
                self._simulate()
            self._graph = cap.graph
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._simulate()
        self.steps += 1

    @contextlib.contextmanager
    def eager(self):
        """Step without the CUDA graph inside this block (a profiler then times each launch); the graph after."""
        graph, use = self._graph, self.use_graph
        self._graph, self.use_graph = None, False
        try:
            yield self
        finally:
            self._graph, self.use_graph = graph, use

    # ---- resets

    def _mask(self, worlds) -> np.ndarray:
        W = self.num_worlds
        if worlds is None:
            return np.ones(W, np.int32)
        try:
            import warp as wp

            if isinstance(worlds, wp.array):
                worlds = worlds.numpy()
        except ImportError:  # pragma: no cover
            pass
        if hasattr(worlds, "detach"):
            worlds = worlds.detach().cpu().numpy()
        worlds = np.asarray(worlds)
        if worlds.dtype == bool or (worlds.shape == (W,) and worlds.dtype != np.int64 and set(np.unique(worlds)) <= {0, 1}):
            return (worlds != 0).astype(np.int32)
        m = np.zeros(W, np.int32)
        m[worlds.astype(np.int64)] = 1
        return m

    @property
    def reset_mask(self):
        """Warp int32 [W]: 1 for the worlds of the last ``reset_worlds`` call."""
        return self._reset_mask

    @property
    def solver_reset_mask(self):
        """Warp bool [W + 1]: ``reset_mask`` as Newton's solver reset takes it (the last entry, the global world,
        stays False); whoever writes ``reset_mask`` for ``reset_selected_worlds`` writes this too."""
        return self._solver_mask

    @property
    def object_pose_input(self):
        """Warp float32 [W, 7]: the object pose each world's next reset puts its object at."""
        return self._obj_pose

    def _set_reset_mask(self, worlds) -> None:
        """Fill the reset masks; a torch bool/int mask on the device stays there (no host round trip)."""
        import warp as wp

        try:
            import torch
        except ImportError:  # pragma: no cover
            torch = None
        if torch is not None and isinstance(worlds, torch.Tensor) and worlds.shape == (self.num_worlds,) \
                and worlds.dtype in (torch.bool, torch.int32):
            m = wp.to_torch(self._reset_mask)
            m.copy_(worlds.to(device=m.device, dtype=torch.int32))
            # MuJoCo's warm start, applied forces and activations of a diverged world would poison it again
            wp.to_torch(self._solver_mask)[: self.num_worlds].copy_(m != 0)
            return
        mask = self._mask(worlds)
        self._reset_mask.assign(mask)
        self._solver_mask.assign(np.concatenate([mask != 0, [False]]))

    def reset_worlds(self, worlds=None, object_poses=None) -> None:
        """Reset the selected worlds: hand to its start (palm pose, fingers 0, targets 0), object to its pose.

        ``worlds``: None (all), a [W] 0/1 or bool mask (e.g. ``scene.flags``), or world ids.
        ``object_poses``: [W,7] (pos, quat xyzw) per world (only the selected rows are read); None keeps
        the last poses given (initially the upright resting pose). Clears those worlds' guard flags.
        """
        import warp as wp

        if object_poses is not None:
            p = self._as_warp(object_poses)
            if p.shape != (self.num_worlds, 7):
                raise ValueError(f"object_poses must have shape ({self.num_worlds}, 7), got {p.shape}")
            wp.copy(self._obj_pose, p)
        self._set_reset_mask(worlds)
        self.reset_selected_worlds()

    def reset_selected_worlds(self) -> None:
        """Reset the worlds the reset masks already select (``reset_mask`` and the solver's mask, as
        ``reset_worlds`` or the env's episode_reset_kernel set them) to the poses in the object-pose input:
        launches only, so a CUDA graph can hold them."""
        import newton
        import warp as wp

        from ugt.sim import physics as K

        self.solver.reset(self.state_0, world_mask=self._solver_mask, flags=0)
        wp.launch(K.reset_worlds, dim=self.num_worlds,
                  inputs=[self._reset_mask, self._hand_coord, self._hand_dof, self._obj_coord, self._obj_dof,
                          self._hand_q, self.hand_dofs, self._obj_pose, self._target_coord, self._target_start,
                          self.palm_body],
                  outputs=[self.state_0.joint_q, self.state_0.joint_qd, self.control.joint_target_q,
                           self.state_0.body_f, self.state_1.body_f, self.flags], device=self.device)
        wp.launch(K.world_mask_to_articulations, dim=self.model.articulation_count,
                  inputs=[self._reset_mask, self.model.articulation_world], outputs=[self._art_mask], device=self.device)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self._art_mask)

    # ---- state views (numpy copies; the env reads the Warp arrays directly)

    def body_q(self) -> np.ndarray:
        return self.state_0.body_q.numpy().reshape(self.num_worlds, self.bodies_per_world, 7)

    def palm_pose(self) -> np.ndarray:
        return self.state_0.body_q.numpy()[self.palm_body.numpy()]

    def object_pose(self) -> np.ndarray:
        return self.state_0.body_q.numpy()[self.obj_body.numpy()]

    def finger_q(self) -> np.ndarray:
        return self.state_0.joint_q.numpy()[self.finger_coord]

    def contact_count(self) -> np.ndarray:
        """Active MuJoCo contacts (total over worlds) after the last substep, for sizing nconmax."""
        d = self.solver.mjw_data
        return int(d.nacon.numpy()[0])

    def solver_iterations(self) -> np.ndarray:
        """[W] the solver's iterations in each world on the last substep (MuJoCo Warp's solver_niter)."""
        return self.solver.mjw_data.solver_niter.numpy().copy()


def _quat_to_mat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------- recording


def save_rollout_usd(scene: Scene, step_fn: Callable[[Scene, int], None], steps: int, path, fps: int | None = None) -> Path:
    """Record ``steps`` control steps of ``scene`` (``step_fn(scene, t)`` advances it) to a USD file.

    Uses Newton's ``newton.viewer.ViewerUSD`` (needs ``usd-core``): every body's pose becomes time samples.
    """
    import newton

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fps = fps or int(round(1.0 / scene.dt))
    viewer = newton.viewer.ViewerUSD(output_path=str(path), fps=fps, up_axis="Z", num_frames=steps + 1)
    viewer.set_model(scene.model)
    t = 0.0
    for i in range(steps + 1):
        viewer.begin_frame(t)
        viewer.log_state(scene.state_0)
        viewer.end_frame()
        if i < steps:
            step_fn(scene, i)
            t += scene.dt
    viewer.close()
    return path
