"""rsl-rl VecEnv over GraspEnv (rsl-rl-lib 5.x: TensorDict observations).

Observation sets: "policy" is the teacher's 272-d vector (a view of the env's buffer); each group is
also there by name, so a runner's ``obs_groups`` can pick groups (e.g. the student's).
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ugt.sim.env import GraspEnv


class GraspVecEnv(VecEnv):
    """``object_feature``: optional ``f(env) -> [W, F]`` tensor; when given, the observations also carry an
    ``object_feature`` group computed each time they are read (e.g. the S-Encoder feature of the posed
    cloud, which the env itself does not compute).

    ``success_every``: every this many steps (a runner's num_steps_per_env) the extras' log gets
    ``/success``, the success rate of the episodes that ended since (one host read per window), when any did.
    """

    def __init__(self, env: GraspEnv, object_feature=None, success_every: int = 1):
        self.env = env
        self.object_feature = object_feature
        self.success_every = max(1, int(success_every))
        self._steps = 0
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.max_episode_length
        self.device = env.torch_device
        self.cfg = env.cfg.model_dump()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.progress_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl may randomise episode starts (init_at_random_ep_len); write into the env's own counter.
        self.env.progress_t.copy_(value.to(self.env.progress_t.dtype))

    def get_observations(self) -> TensorDict:
        # A copy: rsl-rl keeps the observations from act() and stores them after env.step(), which
        # overwrites the env's buffer; views would pair each action with the next observation.
        # The groups are views into that one copy.
        env = self.env
        policy = env.obs_t.clone()
        groups = {name: policy[:, a:a + n] for name, (a, n) in env.layout.items()}
        if self.object_feature is not None:
            groups["object_feature"] = self.object_feature(env)
        return TensorDict({"policy": policy, **groups}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor):
        _, reward, dones, extras = self.env.step(actions)
        self._steps += 1
        if self._steps % self.success_every == 0:
            ended, won = (int(x) for x in torch.stack([t.sum() for t in self.env.pop_episode_stats()]).tolist())
            if ended:
                extras["log"]["/success"] = won / ended
        return self.get_observations(), reward, dones, extras
