"""One synchronous episode per world, as the episode loops that measure success run it (teacher eval, rollout,
``ugt eval``): every world starts together and runs exactly T steps, and only the env's guard ends an episode
early, which then counts as a failure.

``GuardedEpisodes`` keeps the two verdicts that loop needs. ``success``: the env's sticky success flag at the
end, for worlds the guard never reset (the headline figure). ``success_before_guard``: also the worlds that had
reached the goal before the guard's first reset, as the paper's sticky flag would count them (it has no guard).
``held``: the object still at the goal after the last step. The sticky flag also counts an object that reached
the goal and left it (session 21's box teacher: 100% success, every kept trajectory gone from the goal within 32
steps, the box set back on the table), so a grasp that holds is told apart by this one.
"""

from __future__ import annotations

from ugt.sim.physics import FLAG_FAR, FLAG_NONFINITE, FLAG_SPEED

# The guard's flag bits by name: an episode cut short counts under every reason it showed.
GUARD_REASONS = {FLAG_NONFINITE: "non_finite", FLAG_SPEED: "too_fast", FLAG_FAR: "left_workspace"}


def guard_reason_counts(flags, groups, n: int) -> dict[str, list[int]]:
    """Per reason, how many worlds of each group (``groups`` [W] ints in [0, n)) showed it: ``flags`` [W] the
    guard's flag bits a world collected over its episode (``GuardedEpisodes.guard_flags``), as numpy arrays."""
    import numpy as np

    return {name: np.bincount(groups, weights=(flags & bit) != 0, minlength=n).astype(np.int64).tolist()
            for bit, name in GUARD_REASONS.items()}


class GuardedEpisodes:
    """Made after the batch's reset; call ``step(actions)`` in place of ``env.step`` for its T steps."""

    def __init__(self, env):
        import torch

        self.env = env
        self.broken = torch.zeros(env.num_envs, dtype=torch.bool, device=env.torch_device)  # guard reset it
        self.early = torch.zeros_like(self.broken)  # succeeded before its episode's first guard reset
        self.guard_flags = torch.zeros(env.num_envs, dtype=torch.int32, device=env.torch_device)  # why (GUARD_REASONS)

    def step(self, actions):
        """``env.step(actions)``, noting which worlds the guard cut and which had succeeded before it did."""
        import torch

        pre = self.env.success_t.bool()  # read before the step: a guard reset clears the flag with its world
        out = self.env.step(actions)
        cut = out[2].bool()
        self.early |= cut & ~self.broken & pre
        self.broken |= cut
        self.guard_flags |= out[3]["guard_flags"].to(torch.int32)
        return out

    def success(self):
        """[W] bool: the sticky flag after the last step, guard-reset worlds False."""
        return self.env.success_t.bool() & ~self.broken

    def success_before_guard(self):
        """[W] bool: ``success`` or reached the goal before a guard reset."""
        return self.success() | self.early

    def held(self):
        """[W] bool: the object's centre within the success threshold of the goal after the last step,
        guard-reset worlds False."""
        import torch
        import warp as wp

        env = self.env
        d = torch.linalg.norm(env.object_pose_t()[:, :3] - wp.to_torch(env.goal), dim=1)
        return (d < float(env.cfg.reward.success_threshold)) & ~self.broken
