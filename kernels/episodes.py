"""Episode bookkeeping of one env step: which worlds end, which succeeded, and the step's guard counts.

``episode_step_kernel(progress, max_episode_length, flags, success, overflow, bad_actions, cap_bits, reward, terms,
masks, ended, won_count, counts)``, ``dim=W``; inputs:
    progress          wp.array(int32) [W]   steps of the episode so far (this step included)
    max_episode_length int                  an episode times out at this many steps
    flags             wp.array(int32) [W]   the guard's bits this step (1 non-finite, 2 too fast, 4 workspace)
    success           wp.array(int32) [W]   the sticky success flag (rewards.py)
    overflow          wp.array(int32) [W]   MuJoCo Warp's overflow bits; ``cap_bits`` of them mean the solve
                                            stopped at its iteration cap, the rest a capacity overflow
    bad_actions       wp.array(int32) [W]   action entries sanitised this step (physics.py)
outputs:
    reward, terms     wp.array(float32) [W], [W, 6]  the step's reward and its terms, set to 0 in worlds flagged
                                            non-finite (their NaN would reach PPO's returns and the term means)
    masks             wp.array2d(uint8) [3, W]  rows: done (timed out or guard-cut), broken (guard-cut), won
                                            (success flag set and not guard-cut)
    ended, won_count  wp.array(int32) [W]   += done; += won and timed out (the episode counters a logger reads)
    counts            wp.array(int32) [6]   += worlds flagged non-finite, too fast, out of the workspace; bad
                                            action entries; worlds with a capacity overflow; worlds stopped at
                                            the solver cap. The caller zeroes it first (one fill).
``episode_step(...)`` launches it.

``advance_progress_kernel(progress)``, ``dim=W``: progress[w] += 1 (before the observations read it).
``episode_reset_kernel(masks, next_index, next_pose, pose_index, object_pose, scene_pose, progress, success,
actions, reset_mask, solver_mask)``, ``dim=W``: each world whose episode ended (``masks`` row 0) takes the pose
drawn for it this step (``next_index`` int64 [W], ``next_pose`` float32 [W, 7]) into ``pose_index``,
``object_pose`` (the env's) and ``scene_pose`` (the scene's reset input), has progress, success and its previous
action cleared, and is selected in ``reset_mask`` (int32 [W]) and ``solver_mask`` (bool [W + 1], the last entry
untouched); every other world is left as it is and deselected. With these the env's whole step is device work
that a CUDA graph can hold (``EnvConfig.capture_step``).

Why a kernel: these were about 25 torch launches a step (comparisons, masks, six reductions and a stack), 0.13 ms
of GPU time at 16,384 worlds in bench_env run 8's split plus a launch gap each. The counts are added only where
they are non-zero (a few hundred worlds a step at most), so the atomics do not queue on six addresses.
"""

from __future__ import annotations

import warp as wp

COUNTS = (  # the entries of ``counts`` in index order: (name, the key GraspEnv logs it under)
    ("nan_worlds", "/nan_worlds"),  # non-finite state: reset and recovered
    ("guard_speed", "/guard/speed"),  # palm or object faster than the guard's bound
    ("guard_workspace", "/guard/workspace"),  # palm or object left the workspace (e.g. knocked off the table)
    ("bad_actions", "/bad_actions"),  # non-finite or out-of-range action entries, sanitised
    ("overflow_worlds", "/overflow_worlds"),  # solver capacity overflow (raise scene.nconmax / njmax)
    ("solver_capped_worlds", "/solver_capped_worlds"),  # solve stopped at scene.iterations / ls_iterations
)
COUNT_NAMES = tuple(name for name, _ in COUNTS)
# The kernel's indices into ``counts``, by name, so that it and the log cannot disagree on the order
NAN_WORLDS, GUARD_SPEED, GUARD_WORKSPACE, BAD_ACTIONS, OVERFLOW_WORLDS, SOLVER_CAPPED_WORLDS = (
    wp.constant(COUNT_NAMES.index(n)) for n in ("nan_worlds", "guard_speed", "guard_workspace", "bad_actions",
                                                "overflow_worlds", "solver_capped_worlds"))


@wp.kernel
def episode_step_kernel(
    progress: wp.array(dtype=wp.int32),
    max_episode_length: int,
    flags: wp.array(dtype=wp.int32),
    success: wp.array(dtype=wp.int32),
    overflow: wp.array(dtype=wp.int32),
    bad_actions: wp.array(dtype=wp.int32),
    cap_bits: int,
    reward: wp.array(dtype=wp.float32),
    terms: wp.array2d(dtype=wp.float32),
    masks: wp.array2d(dtype=wp.uint8),
    ended: wp.array(dtype=wp.int32),
    won_count: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    w = wp.tid()
    f = flags[w]
    time_out = progress[w] >= max_episode_length
    broken = f != 0
    done = time_out or broken
    won = success[w] != 0 and not broken
    masks[0, w] = wp.where(done, wp.uint8(1), wp.uint8(0))
    masks[1, w] = wp.where(broken, wp.uint8(1), wp.uint8(0))
    masks[2, w] = wp.where(won, wp.uint8(1), wp.uint8(0))
    if done:
        ended[w] = ended[w] + 1
    if won and time_out:
        won_count[w] = won_count[w] + 1
    if (f & 1) != 0:
        wp.atomic_add(counts, NAN_WORLDS, 1)
        # a non-finite world earns nothing this step: a NaN reward would poison every return PPO computes
        reward[w] = 0.0
        for k in range(terms.shape[1]):
            terms[w, k] = 0.0
    if (f & 2) != 0:
        wp.atomic_add(counts, GUARD_SPEED, 1)
    if (f & 4) != 0:
        wp.atomic_add(counts, GUARD_WORKSPACE, 1)
    b = bad_actions[w]
    if b != 0:
        wp.atomic_add(counts, BAD_ACTIONS, b)
    o = overflow[w]
    if (o - (o & cap_bits)) != 0:  # a bit outside the cap's
        wp.atomic_add(counts, OVERFLOW_WORLDS, 1)
    if (o & cap_bits) != 0:
        wp.atomic_add(counts, SOLVER_CAPPED_WORLDS, 1)


def episode_step(progress, max_episode_length: int, flags, success, overflow, bad_actions, cap_bits: int, reward,
                 terms, masks, ended, won_count, counts) -> None:
    """Zero ``counts``, then launch episode_step_kernel over the worlds (see the module docstring)."""
    W = progress.shape[0]
    if masks.shape != (3, W) or counts.shape != (len(COUNT_NAMES),):
        raise ValueError(f"masks must be uint8 [3, {W}] and counts int32 [{len(COUNT_NAMES)}], "
                         f"got {masks.shape} and {counts.shape}")
    counts.zero_()
    wp.launch(episode_step_kernel, dim=W,
              inputs=[progress, int(max_episode_length), flags, success, overflow, bad_actions, int(cap_bits)],
              outputs=[reward, terms, masks, ended, won_count, counts], device=progress.device)


@wp.kernel
def advance_progress_kernel(progress: wp.array(dtype=wp.int32)):
    w = wp.tid()
    progress[w] = progress[w] + 1


@wp.kernel
def episode_reset_kernel(
    masks: wp.array2d(dtype=wp.uint8),
    next_index: wp.array(dtype=wp.int64),
    next_pose: wp.array2d(dtype=wp.float32),
    pose_index: wp.array(dtype=wp.int64),
    object_pose: wp.array2d(dtype=wp.float32),
    scene_pose: wp.array2d(dtype=wp.float32),
    progress: wp.array(dtype=wp.int32),
    success: wp.array(dtype=wp.int32),
    actions: wp.array2d(dtype=wp.float32),
    reset_mask: wp.array(dtype=wp.int32),
    solver_mask: wp.array(dtype=wp.bool),
):
    # the worlds whose episode ended (masks row 0) take their drawn next pose, counters cleared, and are selected
    # in the scene's reset masks; the others are left as they are and deselected
    w = wp.tid()
    done = masks[0, w] != wp.uint8(0)
    reset_mask[w] = wp.where(done, 1, 0)
    solver_mask[w] = done
    if done:
        pose_index[w] = next_index[w]
        for k in range(7):
            object_pose[w, k] = next_pose[w, k]
            scene_pose[w, k] = next_pose[w, k]
        progress[w] = 0
        success[w] = 0
        for j in range(actions.shape[1]):
            actions[w, j] = 0.0


def advance_progress(progress) -> None:
    """progress[w] += 1 for every world (the step's count, before the observations read it)."""
    wp.launch(advance_progress_kernel, dim=progress.shape[0], inputs=[progress], device=progress.device)


def episode_reset(masks, next_index, next_pose, pose_index, object_pose, scene_pose, progress, success, actions,
                  reset_mask, solver_mask) -> None:
    """Launch episode_reset_kernel over the worlds: the ended ones (masks row 0) start their next episode."""
    W = progress.shape[0]
    wp.launch(episode_reset_kernel, dim=W,
              inputs=[masks, next_index, next_pose],
              outputs=[pose_index, object_pose, scene_pose, progress, success, actions, reset_mask, solver_mask],
              device=progress.device)
