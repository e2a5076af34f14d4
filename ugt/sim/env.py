"""The grasp environment: W Newton worlds (hand + table + one object each) with our Warp kernels for
keypoints, hand-object distances, rewards, success and observations (Isaac Lab's direct-env pattern).

One ``step(actions)``:
  pre-physics   actions sanitised (NaN/inf -> 0, clamp to [-1, 1], counted) and applied (Scene)
  physics       ``substeps`` SolverMuJoCo steps; the guard flags non-finite or exploding worlds
  post-physics  keypoints -> distances -> rewards (+ sticky success) -> observations
  dones         time-out at T steps, or a guard flag (an unrecoverable world is reset, not trained on);
                one kernel (kernels/episodes.py) with the step's counts
  reset         the done worlds get a fresh hand and the object pose drawn for them this step from that
                object's stored poses, and their observations are recomputed (masked on the device, every
                step: a step never waits for the host; the vision setting checks on the host first, see
                ``step``). All of it is device work, so ``capture_step`` can replay the step as one CUDA graph

Observation groups (kernels/observations.py, TEACHER_LAYOUT) live in one float32 [W, 272] Warp buffer;
``obs_group(name)`` hands out a torch view that shares its memory (no copies). The student's 128-d
object feature is a separate [W, 128] buffer filled by the encoder stage.

Choices:
- Time: the first time entry is t / T (not the raw step count): the clamp to [-5, 5] would otherwise
  flatten it after 5 steps; the 28-d sin/cos embedding uses the raw step as in the reference.
- Joint forces are MuJoCo's actuator forces per finger dof (``qfrc_actuator``); fingertip force/torque
  is the parent-joint wrench of each distal body (``body_parent_f``), both SolverMuJoCo observables
  read on the last substep.
- A world flagged by the guard is reset at once and reported in ``extras["log"]`` (``/nan_worlds``,
  ``/guard/*``) and ``extras["guard_resets"]``. Its transition counts as a truncation (in
  ``extras["time_outs"]``), so PPO bootstraps through it: the paper resets on time-out only, and with
  per-step rewards that are negative (R_d, R_o) a guard reset that ended the return at 0 made leaving the
  workspace worth more than staying (about 0 against -0.5 / (1 - 0.96) = -12). In the H100 lease of
  session 3 the median teacher's mean episode lasted 31-77 of 200 steps over the first 7 iterations
  (docs/results/logs/lease_h100_episode_lengths_session3.log). The value it
  bootstraps from is V of the last finite observation, taken before the step. ``pop_episode_stats()``
  counts a guard-cut episode as ended and failed, as evaluation does. The ground plane under the table
  (``scene.ground``) keeps an object knocked off the table inside the workspace, so that episode goes on
  instead, and the teacher sees what losing its object costs.
- Logged counts are 0-d device tensors and success rates are read once per logging window
  (``pop_episode_stats``): a per-step host read made the GPU wait on the host every step.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pydantic import Field

from ugt import UgtError
from ugt.config import StrictModel
from ugt.kernels.episodes import COUNTS, advance_progress, episode_reset, episode_step
from ugt.kernels.rewards import LIFT_SPLIT, RewardParams
from ugt.sim.cameras import CameraConfig
from ugt.sim.scene import SOLVER_CAP_BITS, ObjectAsset, SceneConfig, build_scene


class ObsConfig(StrictModel):
    """Observation scales (reference implementation) and the clamp: kernels' ObsScales without its
    time_scale, which the env derives from the episode length (t / T)."""

    joint_vel_scale: float = 0.2
    joint_force_scale: float = 10.0
    wrench_scale: float = 10.0
    obj_angvel_scale: float = 0.2
    clip: float = Field(5.0, gt=0)


class EnvConfig(StrictModel):
    """The ``env`` section of a preset."""

    episode_length: int = Field(200, ge=1)
    goal: tuple[float, float, float] = (0.0, 0.0, 0.9)
    device: str = "auto"
    seed: int = 0
    scene: SceneConfig = Field(default_factory=SceneConfig)
    reward: RewardParams = Field(default_factory=RewardParams)  # weights and thresholds of eq. (1); validated
    obs: ObsConfig = Field(default_factory=ObsConfig)
    # Vision setting: five cameras render every world each step; adds the groups vision_object_state (12:
    # partial-cloud centre + PCA axes), vision_distance (36: keypoints to the partial cloud), partial_cloud
    # [1024, 3] and partial_count. Off by default: rendering costs far more than the physics.
    vision: bool = False
    cameras: CameraConfig = Field(default_factory=CameraConfig)
    # On CUDA, replay the whole step (physics, our kernels, the episode bookkeeping and the reset pass) as one
    # CUDA graph instead of the physics' graph and ~30 launches after it. Off until bench_env has measured it
    # (a case `16384x1/capture_step=true`); ignored on the CPU and with vision (its reset decides on the host).
    capture_step: bool = False


# Where two env configs may differ without changing what a policy meets: where it runs, the reset seed, the
# cameras (a vision student's are set from its stores; a state policy renders none) and how the step is launched.
RUN_ONLY_KEYS = ("device", "seed", "vision", "cameras", "capture_step")


def env_differences(recorded: dict, used: dict, prefix: str = "") -> list[str]:
    """The settings (dotted keys, "scene.multiccd: False -> True") where env config ``used`` differs from
    ``recorded``, both as ``EnvConfig.model_dump(mode="json")``, ``RUN_ONLY_KEYS`` left out at the top; a key one
    of them lacks (an older config) is not reported."""
    out = []
    for k in sorted(set(recorded) & set(used)):
        if not prefix and k in RUN_ONLY_KEYS:
            continue
        a, b = recorded[k], used[k]
        if isinstance(a, dict) and isinstance(b, dict):
            out += env_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a} -> {b}")
    return out


@dataclass
class EnvObject:
    """One object as the env needs it: physics asset, canonical cloud [P,3] (object frame), poses [N,7]."""

    asset: ObjectAsset
    cloud: np.ndarray
    poses: np.ndarray
    category: str = ""
    split: str = ""


def objects_from_library(library_dir: Path, ids: Sequence[str], pose_use: str) -> list[EnvObject]:
    """Load objects (pieces, mass, inertia, cloud) and their stored poses for ``pose_use``."""
    from ugt.assets.library import load_library
    from ugt.sim.poses import load_poses, require_poses

    lib = load_library(library_dir)
    require_poses(library_dir, ids)
    out = []
    for oid in ids:
        e = lib[oid]
        pieces = [(np.asarray(m.vertices), np.asarray(m.faces)) for m in e.pieces()]
        asset = ObjectAsset(oid, pieces, mass=e.mass, inertia=np.asarray(e.inertia), usd_path=str(e.usd_path))
        out.append(EnvObject(asset, e.cloud().astype(np.float32), load_poses(library_dir, oid, pose_use),
                             e.category, e.split))
    return out


NO_LIBRARY = "no --library given: pass the object library with poses (`ugt poses`)"


def stage_objects(library: Path | None, ids: Sequence[str], pose_use: str,
                  given: Sequence[EnvObject] | None = None) -> list[EnvObject]:
    """The objects a stage runs on, ``given`` (tests: one per id) or loaded from ``library``; a UgtError (one
    line) where no library is given or an object has no stored ``pose_use`` poses. Called before the stage
    creates its output."""
    if given is None:
        if library is None:
            raise UgtError(NO_LIBRARY)
        given = objects_from_library(Path(library), ids, pose_use)
    for oid, o in zip(ids, given):
        if len(o.poses) == 0:
            raise UgtError(f"object '{oid}' has no stored {pose_use} poses; run `ugt poses` on its library")
    return list(given)


VISION_GROUPS = ("vision_object_state", "vision_distance", "partial_cloud", "partial_count")


class GraspEnv:
    """W grasp worlds; ``world_objects[w]`` indexes ``objects``. All buffers stay on the device."""

    num_actions = 24

    def __init__(self, objects: Sequence[EnvObject], world_objects, cfg: EnvConfig | None = None):
        import torch
        import warp as wp

        from ugt.kernels.observations import TEACHER_DIM, TEACHER_LAYOUT
        from ugt.kernels.rewards import TERM_NAMES
        from ugt.devices import resolve_device

        self.cfg = cfg = cfg or EnvConfig()
        if not objects:
            raise UgtError("GraspEnv needs at least one object")
        for o in objects:
            if len(o.poses) == 0:
                raise UgtError(f"object '{o.asset.id}' has no stored poses; run `ugt poses` on its library")
        self.objects = list(objects)
        self.world_objects = np.asarray(world_objects, np.int64).ravel()
        device = resolve_device(cfg.device)
        self.scene = build_scene([o.asset for o in objects], self.world_objects, cfg.scene, device)
        self._obj_body_t = wp_to_torch(self.scene.obj_body).long()  # each world's object body (object_pose_t)
        sc = self.scene
        self.device = sc.device
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        W = self.num_envs = sc.num_worlds
        self.max_episode_length = cfg.episode_length
        spec = sc.spec

        i32 = lambda a: wp.array(np.asarray(a, np.int32), dtype=wp.int32, device=self.device)  # noqa: E731
        # ---- static tables (per-world indices; every world has the same hand layout)
        self.hand_body_start = i32(sc.first_body)
        names = sc.body_names
        self.kp_body = i32([names.index(b) for b in spec.keypoint_bodies])
        self.kp_offset = wp.array(np.asarray(spec.keypoint_offsets, np.float32), dtype=wp.vec3, device=self.device)
        self.palm_rel = names.index(spec.palm)
        self.tip_rel = i32(sc.tip_body[0] - sc.first_body[0])
        self.finger_q_start = i32(sc.finger_coord[:, 0])
        self.finger_q_offset = i32(sc.finger_coord[0] - sc.finger_coord[0, 0])
        self.finger_qd_start = i32(sc.finger_dof[:, 0])
        self.finger_qd_offset = i32(sc.finger_dof[0] - sc.finger_dof[0, 0])
        self.q_lower = wp.array(sc.finger_lo, dtype=wp.float32, device=self.device)
        self.q_upper = wp.array(sc.finger_hi, dtype=wp.float32, device=self.device)
        self.q_open = wp.array(np.asarray(spec.q_open, np.float32), dtype=wp.float32, device=self.device)
        self.goal = wp.array(np.tile(np.asarray(cfg.goal, np.float32), (W, 1)), dtype=wp.vec3, device=self.device)
        P = max(len(o.cloud) for o in objects)
        clouds = np.stack([np.resize(o.cloud, (P, 3)) for o in objects]).astype(np.float32)
        self.clouds = wp.array(clouds, dtype=wp.vec3, device=self.device)
        self.world_object = i32(self.world_objects)

        # ---- per-step buffers
        K = len(spec.keypoint_bodies)
        self.keypoints = wp.zeros((W, K), dtype=wp.vec3, device=self.device)
        self.dist = wp.zeros((W, K), dtype=wp.float32, device=self.device)
        self.mean_dist = wp.zeros(W, dtype=wp.float32, device=self.device)
        self.reward = wp.zeros(W, dtype=wp.float32, device=self.device)
        self.lift = wp.zeros(W, dtype=wp.float32, device=self.device)  # lowest cloud point above the table [m]
        self.lift_low = wp.zeros((W, LIFT_SPLIT), dtype=wp.float32, device=self.device)  # object_lift's scratch
        self.terms = wp.zeros((W, len(TERM_NAMES)), dtype=wp.float32, device=self.device)
        self.success = wp.zeros(W, dtype=wp.int32, device=self.device)
        self.progress = wp.zeros(W, dtype=wp.int32, device=self.device)
        self.obs = wp.zeros((W, TEACHER_DIM), dtype=wp.float32, device=self.device)
        self.object_feature = wp.zeros((W, 128), dtype=wp.float32, device=self.device)
        self.layout = TEACHER_LAYOUT
        self.sensor = None
        if cfg.vision:
            from ugt.sim.cameras import PartialCloudSensor

            self.sensor = PartialCloudSensor(sc, cfg.cameras)
            self.vision_dist = wp.zeros((W, K), dtype=wp.float32, device=self.device)
            self.vision_mean = wp.zeros(W, dtype=wp.float32, device=self.device)
            self.vision_obs = wp.zeros((W, 12 + K), dtype=wp.float32, device=self.device)
            self.vision_obs_t = wp.to_torch(self.vision_obs)
            self.vision_dist_t = wp.to_torch(self.vision_dist)
        self.term_names = TERM_NAMES

        # torch views (shared memory)
        self.obs_t = wp.to_torch(self.obs)
        self.reward_t = wp.to_torch(self.reward)
        self.terms_t = wp.to_torch(self.terms)
        self.success_t = wp.to_torch(self.success)
        self.progress_t = wp.to_torch(self.progress)
        self.flags_t = wp.to_torch(sc.flags)
        self.actions_t = wp.to_torch(sc.actions)
        self.overflow_t = wp.to_torch(sc.observables.overflow)

        # All objects' pose tables in one tensor: a world draws row offset[obj] + U * count[obj], on the device.
        tables = [torch.as_tensor(o.poses, dtype=torch.float32) for o in objects]
        self._poses = torch.cat(tables).to(self.torch_device)
        counts = torch.tensor([len(t) for t in tables], dtype=torch.long)
        offsets = torch.cumsum(counts, 0) - counts
        w_obj = torch.as_tensor(self.world_objects, dtype=torch.long)
        self._world_pose_count = counts[w_obj].to(self.torch_device)
        self._world_pose_offset = offsets[w_obj].to(self.torch_device)
        self._gen = torch.Generator(device=self.torch_device).manual_seed(cfg.seed)
        self._pose_index = torch.zeros(W, dtype=torch.long, device=self.torch_device)
        self._object_pose = torch.zeros(W, 7, dtype=torch.float32, device=self.torch_device)
        # Each step draws every world's next pose (the one it starts from if its episode ends this step), so the
        # reset itself is device work (episode_reset_kernel); the draw is the one reset_idx made every step.
        self._next_index = torch.zeros(W, dtype=torch.long, device=self.torch_device)
        self._next_pose = torch.zeros(W, 7, dtype=torch.float32, device=self.torch_device)
        # The step's outputs, saved before the reset pass rewrites the reset worlds' rewards, terms and flags
        self.reward_out = wp.zeros(W, dtype=wp.float32, device=self.device)
        self.terms_out = wp.zeros((W, len(TERM_NAMES)), dtype=wp.float32, device=self.device)
        self.flags_out = wp.zeros(W, dtype=wp.int32, device=self.device)
        self.reward_out_t, self.terms_out_t = wp.to_torch(self.reward_out), wp.to_torch(self.terms_out)
        self.flags_out_t = wp.to_torch(self.flags_out)
        # Warp views of the pose tensors episode_reset_kernel reads and writes (updated in place, never rebound)
        self._pose_views = tuple(wp.from_torch(t) for t in (self._next_index, self._next_pose, self._pose_index,
                                                             self._object_pose))
        self._step_graph = None
        self._graph_episode_length = None  # a graph holds the episode length it was captured with
        self.steps = 0
        # Episodes ended and succeeded (timed out with the sticky flag set, not guard-cut) per world, since
        # the last pop_episode_stats(): success rates are read once per logging window, not every step.
        self.ended = wp.zeros(W, dtype=wp.int32, device=self.device)
        self.won_count = wp.zeros(W, dtype=wp.int32, device=self.device)
        self.ended_t, self.won_t = wp.to_torch(self.ended), wp.to_torch(self.won_count)
        # episode_step's outputs: rows done / broken / won, and the step's counts (kernels/episodes.py)
        self.episode_masks = wp.zeros((3, W), dtype=wp.uint8, device=self.device)
        self.episode_masks_t = wp.to_torch(self.episode_masks)
        self.step_counts = wp.zeros(len(COUNTS), dtype=wp.int32, device=self.device)
        self.step_counts_t = wp.to_torch(self.step_counts)
        self.reset()

    def pop_episode_stats(self):
        """(ended [W], succeeded [W]) episodes per world since the last call, on the device; clears them."""
        out = self.ended_t.clone(), self.won_t.clone()
        self.ended_t.zero_()
        self.won_t.zero_()
        return out

    # ---- views

    def object_pose_t(self):
        """[W, 7] (x, y, z, qx, qy, qz, qw) of each world's object, on the device (no host copy)."""
        return wp_to_torch(self.scene.state_0.body_q)[self._obj_body_t]  # state_0 re-read: the scene swaps it

    def obs_group(self, name: str):
        """Torch view [W, size] of one observation group (shares memory with the Warp buffer)."""
        if name == "object_feature":
            return wp_to_torch(self.object_feature)
        if name in VISION_GROUPS:
            if self.sensor is None:
                raise UgtError(f"observation group '{name}' needs the vision setting: set env.vision: true")
            return {"vision_object_state": lambda: self.vision_obs_t[:, :12],
                    "vision_distance": lambda: self.vision_obs_t[:, 12:],
                    "partial_cloud": lambda: self.sensor.points,
                    "partial_count": lambda: self.sensor.count}[name]()
        if name not in self.layout:
            raise UgtError(f"unknown observation group '{name}' (known: {', '.join(self.layout)}, object_feature)")
        a, n = self.layout[name]
        return self.obs_t[:, a:a + n]

    @property
    def pose_index(self):
        """Index (into the object's stored poses of this use) of each world's current episode."""
        return self._pose_index

    # ---- direct-env steps

    def _draw_poses(self, mask, pose_index=None) -> None:
        """Pick a stored pose for every masked world: uniformly from its own object's table, or the given
        indices [W] (rollout and evaluation start episode i from pose i, using every pose once)."""
        import torch

        if pose_index is None:
            self._draw_next_poses()  # the step's own draw; the step draws again before it reads them
            idx = self._next_index
        else:
            idx = torch.as_tensor(pose_index, dtype=torch.long, device=self.torch_device)
            if idx.shape != (self.num_envs,) or bool(((idx < 0) | (idx >= self._world_pose_count)).any()):
                raise UgtError(f"pose_index must be [{self.num_envs}] indices within each world's stored poses")
        # in place: the step's kernels and its CUDA graph hold these tensors' memory
        self._pose_index.copy_(torch.where(mask, idx, self._pose_index))
        self._object_pose.copy_(torch.where(mask[:, None], self._poses[self._world_pose_offset + self._pose_index],
                                            self._object_pose))

    def _draw_next_poses(self) -> None:
        """Every world's next pose, drawn uniformly from its object's table (used where its episode ends)."""
        import torch

        u = torch.rand(self.num_envs, generator=self._gen, device=self.torch_device)
        torch.minimum((u * self._world_pose_count).long(), self._world_pose_count - 1, out=self._next_index)
        torch.index_select(self._poses, 0, self._world_pose_offset + self._next_index, out=self._next_pose)

    def reset_idx(self, mask, pose_index=None) -> None:
        """Reset the masked worlds (torch bool [W]): new object pose (drawn, or ``pose_index``), hand at its
        start, counters cleared. Everything stays on the device: no host synchronisation."""
        self._draw_poses(mask, pose_index)
        self.scene.reset_worlds(mask, self._object_pose)
        self.progress_t.masked_fill_(mask, 0)
        self.success_t.masked_fill_(mask, 0)
        self.actions_t.masked_fill_(mask[:, None], 0.0)  # the previous-action observation of a fresh episode

    def reset_to(self, pose_index):
        """Reset every world, world w starting from its object's stored pose ``pose_index[w]``."""
        import torch

        self.reset_idx(torch.ones(self.num_envs, dtype=torch.bool, device=self.torch_device), pose_index)
        self._post_physics()
        return self.obs_t

    def reset(self):
        import torch

        self.reset_idx(torch.ones(self.num_envs, dtype=torch.bool, device=self.torch_device))
        self._post_physics()
        return self.obs_t

    def _post_physics(self, world_mask=None) -> None:
        """keypoints -> distances -> rewards/success -> observations, all Warp kernels on the device.

        ``world_mask`` (Warp int32 [W]): only those worlds (the pass after a reset; every other world's
        state is untouched by the reset, so its outputs would come out the same)."""
        from ugt.kernels.distance import object_distance
        from ugt.kernels.keypoints import compute_keypoints
        from ugt.kernels.observations import ObsScales, assemble_teacher_obs
        from ugt.kernels.rewards import compute_rewards, object_lift

        sc, c = self.scene, self.cfg
        st = sc.state_0
        m = world_mask
        compute_keypoints(st.body_q, self.kp_body, self.kp_offset, self.hand_body_start, out=self.keypoints,
                          world_mask=m)
        object_distance(self.keypoints, self.clouds, self.world_object, st.body_q, sc.obj_body,
                        dist=self.dist, mean=self.mean_dist, world_mask=m)
        object_lift(self.clouds, self.world_object, st.body_q, sc.obj_body, c.scene.table_top, lift=self.lift,
                    world_mask=m, low=self.lift_low)
        compute_rewards(c.reward, self.mean_dist, st.joint_q, self.finger_q_start,
                        self.finger_q_offset, self.q_open, sc.actions, st.body_q, sc.obj_body, self.goal,
                        self.success, self.lift, reward=self.reward, terms=self.terms, world_mask=m)
        o = c.obs
        scales = ObsScales(o.joint_vel_scale, o.joint_force_scale, o.wrench_scale, o.obj_angvel_scale,
                           1.0 / c.episode_length, o.clip)
        obs_f = sc.observables if c.scene.record_forces else None
        assemble_teacher_obs(
            self.obs, body_q=st.body_q, body_qd=st.body_qd, hand_body_start=self.hand_body_start,
            palm_body=self.palm_rel, fingertip_body=self.tip_rel, joint_q=st.joint_q, joint_qd=st.joint_qd,
            finger_q_start=self.finger_q_start, finger_q_offset=self.finger_q_offset,
            finger_qd_start=self.finger_qd_start, finger_qd_offset=self.finger_qd_offset,
            q_lower=self.q_lower, q_upper=self.q_upper, actions=sc.actions, object_body=sc.obj_body,
            goal=self.goal, dist=self.dist, progress=self.progress,
            joint_force=obs_f.qfrc_actuator if obs_f is not None else None,
            body_wrench=obs_f.body_parent_f if obs_f is not None else None,
            scales=scales, layout=self.layout, world_mask=m,
        )
        if self.sensor is not None:
            self._vision_observations()

    def _vision_observations(self) -> None:
        """Render the partial clouds; the 12-d state and the 36 distances to them, clamped like the rest."""
        from ugt.kernels.distance import partial_distance

        self.sensor.update()
        partial_distance(self.keypoints, self.sensor.points_wp, self.sensor.count_wp,
                         dist=self.vision_dist, mean=self.vision_mean)
        clip = self.cfg.obs.clip
        self.vision_obs_t[:, :12] = self.sensor.vision_state.clamp(-clip, clip)
        self.vision_obs_t[:, 12:] = self.vision_dist_t.clamp(-clip, clip)

    def _advance(self, in_graph: bool = False) -> None:
        """Physics, progress, our kernels and the episode bookkeeping: device work only (without vision)."""
        import warp as wp

        sc = self.scene
        if in_graph:
            sc._simulate()  # into this graph, not the scene's own
        else:
            sc.step()
        advance_progress(self.progress)
        self._post_physics()
        wp.copy(self.reward_out, self.reward)
        wp.copy(self.terms_out, self.terms)
        wp.copy(self.flags_out, sc.flags)
        episode_step(self.progress, self.max_episode_length, sc.flags, self.success, sc.observables.overflow,
                     sc.bad_actions, SOLVER_CAP_BITS, self.reward_out, self.terms_out, self.episode_masks,
                     self.ended, self.won_count, self.step_counts)

    def _reset_ended(self) -> None:
        """The worlds whose episode ended start their next one (this step's drawn pose), then their outputs are
        recomputed (the masked pass): device work only."""
        sc = self.scene
        episode_reset(self.episode_masks, *self._pose_views, sc.object_pose_input,
                      self.progress, self.success, sc.actions, sc.reset_mask, sc.solver_reset_mask)
        sc.reset_selected_worlds()
        self._post_physics(sc.reset_mask)

    def _graph_ready(self) -> bool:
        """Whether this step replays the whole-step graph: where ``capture_step`` is on, on CUDA (the scene's
        graphs on: ``Scene.eager`` turns them off for a profiler) and without vision; captured on the second step
        (the first loads the kernels) and again if the episode length it holds has changed."""
        import warp as wp

        if not (self.cfg.capture_step and self.scene.use_graph and self.sensor is None):
            return False
        if self._step_graph is not None and self._graph_episode_length == self.max_episode_length:
            return True
        if self.steps < 1:
            return False
        wp.synchronize_device(self.device)  # the caller's work may still be queued (no per-step host wait)
        with wp.ScopedCapture(device=self.device) as cap:
            self._advance(in_graph=True)
            self._reset_ended()
        self._step_graph, self._graph_episode_length = cap.graph, self.max_episode_length
        return True

    def step(self, actions):
        """Advance one control step. Returns (obs [W,272], reward [W], dones [W], extras)."""
        import torch
        import warp as wp

        sc = self.scene
        sc.set_actions(actions)
        self._draw_next_poses()
        if self._graph_ready():
            wp.capture_launch(self._step_graph)
            sc.steps += 1
        else:
            self._advance()
            # The vision pass renders every world: only worth it when some world did reset (one sync, small
            # beside the rendering). Otherwise the masked pass runs every step and skips the worlds not reset.
            if self.sensor is None or bool(self.episode_masks_t[0].any()):
                self._reset_ended()
        self.steps += 1
        # No host synchronisation: the counts stay on the device (0-d tensors; a logger averages them when it
        # writes) and the reset was masked on the device. The host then queues the next step while the GPU runs
        # this one: the sync that decided whether to reset left the GPU idle for the host's launches. Each
        # output is a fresh tensor: a caller may keep this step's past the next one.
        masks = self.episode_masks_t.bool()
        dones, broken, won = masks[0], masks[1], masks[2]
        counts = self.step_counts_t.clone()
        extras = {
            "time_outs": dones,  # every reset is a truncation (bootstrapped); see the module docstring
            "guard_resets": broken,
            "guard_flags": self.flags_out_t.clone(),  # per world: 1 non-finite, 2 too fast, 4 left the workspace
            "episode_success": won,  # this step's ended episodes succeeded where dones & episode_success
            "log": {
                **{key: counts[i] for i, (_, key) in enumerate(COUNTS)},  # the step's guard counts (kernels/episodes.py)
                **dict(zip((f"/reward/{n}" for n in self.term_names), self.terms_out_t.mean(0))),  # one launch
            },
        }
        return self.obs_t, self.reward_out_t.clone(), dones.to(torch.long), extras


def pose_env(objects, world_objects, cfg: EnvConfig) -> GraspEnv:
    """A GraspEnv whose episodes never time out on their own: rollout and evaluation run synchronous rounds
    of T steps and start each episode from a chosen stored pose with ``reset_to`` (every pose used once)."""
    env = GraspEnv(objects, world_objects, cfg)
    env.max_episode_length = 1 << 30
    return env


def wp_to_torch(a):
    import warp as wp

    return wp.to_torch(a)
