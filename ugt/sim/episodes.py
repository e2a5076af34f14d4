"""One synchronous episode per world, as the episode loops that measure success run it (teacher eval, rollout,
``ugt eval``): every world starts together and runs exactly T steps, and only the env's guard ends an episode
early, which then counts as a failure.

``GuardedEpisodes`` keeps the two verdicts that loop needs. ``success``: the env's sticky success flag at the
end, for worlds the guard never reset (the headline figure). ``success_before_guard``: also the worlds that had
reached the goal before the guard's first reset, as the paper's sticky flag would count them (it has no guard).
``held``: the object still at the goal after the last step. The sticky flag also counts an object that reached
the goal and left it (session 21's box teacher: 100% success, every kept trajectory gone from the goal within 32
steps, the box set back on the table), so a grasp that holds is told apart by this one. ``steps_at_goal`` and
``last_at_goal`` say how long an episode kept its object there and when it last was: a policy that reaches the goal
and lets go is told apart from one that never holds (``hold_summary``).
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


def hold_summary(steps_at_goal, last_at_goal, success, held, groups, n: int) -> list[dict]:
    """Per group (``groups`` [W] ints in [0, n)), from [W] numpy arrays of one batch of episodes: the steps each
    spent at the goal (summed, with the episode count, so batches add up), and of the episodes that reached the
    goal but did not hold it to the end (``left_goal``), the step they were last there (a list, so a median can
    be taken over batches)."""
    import numpy as np

    left = np.asarray(success, bool) & ~np.asarray(held, bool)
    out = []
    for g in range(n):
        m = np.asarray(groups) == g
        out.append({"episodes": int(m.sum()), "steps_at_goal": int(np.asarray(steps_at_goal)[m].sum()),
                    "left_goal": int((left & m).sum()),
                    "left_goal_last_steps": [int(x) for x in np.asarray(last_at_goal)[left & m]]})
    return out


def hold_fields(tally: dict) -> dict:
    """The per-object hold figures for a results file from ``hold_summary`` tallies added over batches:
    ``mean_steps_at_goal`` (of the episode's T), ``left_goal`` (reached the goal, not there after the last step)
    and ``left_goal_last_step_median`` (when those were last at the goal; None where none left)."""
    import numpy as np

    e, last = tally["episodes"], tally["left_goal_last_steps"]
    return {"mean_steps_at_goal": round(tally["steps_at_goal"] / e, 2) if e else None,
            "left_goal": tally["left_goal"],
            "left_goal_last_step_median": float(np.median(last)) if last else None}


def add_tallies(a: dict | None, b: dict) -> dict:
    """Two ``hold_summary`` entries of one group added (``a`` None: ``b``)."""
    if a is None:
        return {k: (list(v) if isinstance(v, list) else v) for k, v in b.items()}
    return {k: a[k] + b[k] for k in a}


class GuardedEpisodes:
    """Made after the batch's reset; call ``step(actions)`` in place of ``env.step`` for its T steps."""

    def __init__(self, env):
        import torch

        self.env = env
        self.broken = torch.zeros(env.num_envs, dtype=torch.bool, device=env.torch_device)  # guard reset it
        self.early = torch.zeros_like(self.broken)  # succeeded before its episode's first guard reset
        self.guard_flags = torch.zeros(env.num_envs, dtype=torch.int32, device=env.torch_device)  # why (GUARD_REASONS)
        self.steps_at_goal = torch.zeros(env.num_envs, dtype=torch.int32, device=env.torch_device)
        self.last_at_goal = torch.full((env.num_envs,), -1, dtype=torch.int32, device=env.torch_device)  # step index
        self.at_goal_now = torch.zeros_like(self.broken)  # set by each step
        self._t = 0

    def step(self, actions):
        """``env.step(actions)``, noting which worlds the guard cut and which had succeeded before it did."""
        import torch

        pre = self.env.success_t.bool()  # read before the step: a guard reset clears the flag with its world
        out = self.env.step(actions)
        cut = out[2].bool()
        self.early |= cut & ~self.broken & pre
        self.broken |= cut
        self.guard_flags |= out[3]["guard_flags"].to(torch.int32)
        self.at_goal_now = self.at_goal()  # [W] after this step (a loop that needs it per step reads it here)
        at = self.at_goal_now & ~self.broken  # a guard-reset world's later steps start a new episode: not counted
        self.steps_at_goal += at.to(torch.int32)
        self.last_at_goal = torch.where(at, torch.full_like(self.last_at_goal, self._t), self.last_at_goal)
        self._t += 1
        return out

    def success(self):
        """[W] bool: the sticky flag after the last step, guard-reset worlds False."""
        return self.env.success_t.bool() & ~self.broken

    def success_before_guard(self):
        """[W] bool: ``success`` or reached the goal before a guard reset."""
        return self.success() | self.early

    def at_goal(self):
        """[W] bool: the object's centre within the success threshold of the goal now."""
        import torch
        import warp as wp

        env = self.env
        d = torch.linalg.norm(env.object_pose_t()[:, :3] - wp.to_torch(env.goal), dim=1)
        return d < float(env.cfg.reward.success_threshold)

    def held(self):
        """[W] bool: the object at the goal after the last step (``at_goal``), guard-reset worlds False."""
        return self.at_goal() & ~self.broken
