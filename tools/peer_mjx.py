"""The MJX peer of tools/bench_env.py: the same hand + table + box scene stepped by MJX (mujoco-mjx on JAX).

Same physics settings as ugt.sim.scene: dt 1/60 with 2 substeps, its solver cap, implicitfast (pyramidal cone: MJX 3.17 and 4.1 lack
elliptic for condim-1 geoms), palm 4 kg,
palm damping as a rate of 100/s (per-dof damping 100 x hand mass / x hand inertia), finger armature 0.005,
finger kp x4, hand gravity compensated, random actions in [-1, 1] (wrist wrench via xfrc_applied, finger
targets by the same mapping). MJX has no multi-CCD, so its box rests on fewer contact points.

    python tools/peer_mjx.py --worlds 4096 --steps 200
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def build_mj_model(box_size: float = 0.06, hand: str | None = None):
    import mujoco

    from ugt.assets.hand import hand_spec, write_hand_mjcf
    from ugt.sim.scene import SceneConfig

    cfg = SceneConfig()
    spec_h = hand_spec()
    path = hand or write_hand_mjcf(Path(tempfile.mkdtemp(prefix="ugt_mjx_")), visual_meshes=False)
    spec = mujoco.MjSpec.from_file(str(path))
    spec.option.timestep = cfg.dt / cfg.substeps
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # MJX (3.17 and 4.1: "condim=1 with ConeType.ELLIPTIC not implemented") has no elliptic cone for the hand's
    # condim-1 geoms: it runs pyramidal (ours: elliptic).
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.impratio = cfg.impratio
    # the same solver cap as ours (6 / 3 since session 34; MuJoCo's 100 / 50 otherwise)
    spec.option.iterations = cfg.iterations
    spec.option.ls_iterations = cfg.ls_iterations
    palm = spec.body(spec_h.palm)
    palm.pos = list(spec_h.start_pos)
    q = spec_h.start_quat_xyzw
    palm.quat = [q[3], q[0], q[1], q[2]]  # MuJoCo quaternions are w-first
    for b in spec.bodies:  # before compile: MuJoCo counts gravcomp bodies at compile time
        if b.name:
            b.gravcomp = 1.0
    wb = spec.worldbody
    wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5, 0.5, 0.3], pos=[0, 0, 0.3], friction=[1, 0.005, 0.0001])
    h = box_size / 2
    verts = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], np.float64)
    spec.add_mesh(name="box_obj", uservert=verts.ravel().tolist())
    obj = wb.add_body(name="object", pos=[0, 0, 0.6 + h])
    obj.add_freejoint()
    obj.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="box_obj", density=cfg.object_density,
                 friction=[1, 0.005, 0.0001])
    m = spec.compile()
    # Scene tuning written into the compiled model, as ugt.sim.scene does into the Newton model.
    pid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, spec_h.palm)
    scale = cfg.palm_mass / m.body_mass[pid]
    m.body_mass[pid] = cfg.palm_mass
    m.body_inertia[pid] *= scale
    hand_bodies = [b for b in range(1, m.nbody) if m.body_rootid[b] == pid]
    hand_mass = float(m.body_mass[hand_bodies].sum())
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    inertia = float(np.mean(np.linalg.eigvalsh(_composite_inertia(m, d, hand_bodies, pid))))
    m.dof_damping[0:3] = cfg.palm_damping_rate * hand_mass
    m.dof_damping[3:6] = cfg.palm_damping_rate * inertia
    m.dof_armature[6:6 + 22] = cfg.finger_armature
    m.actuator_gainprm[:, 0] *= cfg.finger_kp_scale
    m.actuator_biasprm[:, 1] *= cfg.finger_kp_scale
    return m, pid


def _composite_inertia(m, d, bodies, root) -> np.ndarray:
    origin = d.xpos[root]
    total = np.zeros((3, 3))
    for b in bodies:
        R = d.ximat[b].reshape(3, 3) @ _quat_mat(m.body_iquat[b])
        c = d.xipos[b] - origin
        total += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (c @ c * np.eye(3) - np.outer(c, c))
    return total


def _quat_mat(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def time_mjx(worlds: int, steps: int = 200, seed: int = 0, hand: str | None = None) -> dict:
    """env-steps/s of MJX on this machine's default JAX device (random actions, 2 substeps per step)."""
    try:
        import jax
        import jax.numpy as jnp
        from mujoco import mjx

        from ugt.sim.scene import SceneConfig

        cfg = SceneConfig()
        m, pid = build_mj_model(hand=hand)
        # the JAX implementation by name: MJX 4 can also run MuJoCo Warp under JAX (MJX_GPU_DEFAULT_WARP=true), which
        # would be our own physics again, not the peer
        mx = mjx.put_model(m, impl="jax")
        lo, hi = (jnp.asarray(m.actuator_ctrlrange[:, i]) for i in (0, 1))
        fs, ts = cfg.force_scale, cfg.torque_scale

        def one(d, a):
            xfrc = jnp.zeros((m.nbody, 6)).at[pid].set(jnp.concatenate([a[:3] * fs, a[3:6] * ts]))
            d = d.replace(ctrl=lo + (a[6:] + 1.0) * 0.5 * (hi - lo), xfrc_applied=xfrc)
            for _ in range(cfg.substeps):
                d = mjx.step(mx, d)
            return d

        step = jax.jit(jax.vmap(one))
        d0 = mjx.make_data(mx, impl="jax")
        batch = jax.vmap(lambda _: d0)(jnp.arange(worlds))
        key = jax.random.PRNGKey(seed)
        t_compile = time.perf_counter()
        a = jax.random.uniform(key, (worlds, 24), minval=-1.0, maxval=1.0)
        batch = step(batch, a)
        jax.block_until_ready(batch.qpos)
        t_compile = time.perf_counter() - t_compile
        t = time.perf_counter()
        for i in range(steps):
            key, sub = jax.random.split(key)
            a = jax.random.uniform(sub, (worlds, 24), minval=-1.0, maxval=1.0)
            batch = step(batch, a)
        jax.block_until_ready(batch.qpos)
        sec = time.perf_counter() - t
        nan = int(jnp.sum(~jnp.all(jnp.isfinite(batch.qpos), axis=1)))
        return {"worlds": worlds, "steps": steps, "steps_per_s": round(worlds * steps / sec),
                "compile_s": round(t_compile, 1), "nan_worlds_at_end": nan, "jax": jax.__version__,
                "jax_device": str(jax.devices()[0]), "mujoco": __import__("mujoco").__version__, "impl": "jax"}
    except Exception as exc:  # the peer is reported, never allowed to sink our benchmark
        return {"worlds": worlds, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}", "steps_per_s": None}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worlds", type=int, default=4096)
    p.add_argument("--steps", type=int, default=200)
    a = p.parse_args()
    print(json.dumps(time_mjx(a.worlds, a.steps)))
