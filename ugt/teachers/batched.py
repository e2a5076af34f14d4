"""K rsl-rl PPO teachers driven as one: batched act and batched update (ugt.teachers.multi).

Measured on an H100 (docs/results/logs/lease_h100_pipeline_excerpt.log): with 16 teachers in one env, the
16 separate ``PPO.update`` calls took a median 0.18 s per teacher-iteration against 0.061 s of collection.
Each update is
20 mini-batch steps of a 1024-1024-512-512 actor-critic, each with several host synchronisations (the
adaptive-KL test and three ``.item()`` calls), so the GPU mostly waits for Python. ``BatchedPPO``
runs the same algorithm for all K teachers at once: the weights of layer j of every teacher are one
[K, out, in] tensor, a mini-batch step is one ``bmm`` chain, and nothing leaves the device until the end.
``act`` does the same for collection: one batched actor and critic forward for the K teachers' worlds,
whose results go into each teacher's own rsl-rl transition (``process_env_step`` stays rsl-rl's).

It is rsl-rl's ``PPO.update`` (rsl-rl-lib 5.5), term by term, for K independent teachers:
  * mini-batches: one ``torch.randperm`` per teacher per update, drawn in teacher order and reused by every
    epoch (rsl-rl's update also draws an unused action sample per mini-batch, so after the first teacher
    the random stream differs from K sequential updates; the algorithm does not);
  * adaptive KL: each teacher's learning rate follows its own mean KL (x1.5 / /1.5, within [1e-5, 1e-2]),
    set before that mini-batch's optimizer step;
  * clipped surrogate, clipped value loss, entropy term, gradient-norm clipping of actor and critic
    separately, Adam (torch's defaults) with each teacher's learning rate.
``act`` is rsl-rl's ``PPO.act`` for each teacher: Gaussian sample around the actor's mean, log-probability,
critic value, distribution parameters and observation into ``alg.transition``.
The K rsl-rl PPO objects stay the source of truth for everything else: their parameters and Adam moments
are re-pointed into the stacked tensors (shared storage), so their ``act``, ``save`` and the checkpoints
are unchanged. ``tests/test_batched_ppo.py`` checks that one batched update gives the K sequential
updates' weights, learning rates and losses.

Supported: feed-forward ``MLPModel`` actor and critic without observation normalisation, a scalar-std
Gaussian head, Adam, no RND, symmetry or multi-GPU; ``supported(algs)`` says why not otherwise, and the
caller then keeps rsl-rl's own update.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def supported(algs) -> str | None:
    """None if ``BatchedPPO`` can take these PPO objects, else the reason it cannot."""
    from rsl_rl.modules.distribution import GaussianDistribution

    a0 = algs[0]
    keys = ("clip_param", "num_learning_epochs", "num_mini_batches", "value_loss_coef", "entropy_coef",
            "max_grad_norm", "use_clipped_value_loss", "desired_kl", "schedule", "normalize_advantage_per_mini_batch")
    for alg in algs:
        if alg.rnd or alg.symmetry or alg.is_multi_gpu:
            return "RND, symmetry or multi-GPU PPO"
        if getattr(alg, "use_mixed_precision", False):
            return "mixed precision"
        if alg.actor.is_recurrent or alg.critic.is_recurrent:
            return "recurrent models"
        for m in (alg.actor, alg.critic):
            if not isinstance(m.obs_normalizer, nn.Identity):
                return "observation normalisation"
            if any(not isinstance(layer, (nn.Linear, nn.ELU, nn.ReLU, nn.Tanh, nn.SELU, nn.LeakyReLU))
                   for layer in m.mlp):
                return "an MLP layer other than Linear and an elementwise activation"
        d = alg.actor.distribution
        if type(d) is not GaussianDistribution or d.std_type != "scalar":
            return "an actor head other than rsl-rl's scalar-std GaussianDistribution"
        opt = alg.optimizer
        if type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1:
            return "an optimizer other than one-group Adam"
        g = opt.param_groups[0]
        if g["betas"] != (0.9, 0.999) or g["eps"] != 1e-8 or g["weight_decay"] != 0 or g["amsgrad"] or g["maximize"]:
            return "Adam settings other than torch's defaults"
        if any(getattr(alg, k) != getattr(a0, k) for k in keys):
            return "teachers with different PPO settings"
        if alg.actor.obs_groups != alg.critic.obs_groups or alg.actor.obs_groups != a0.actor.obs_groups:
            return "actor and critic reading different observation groups"
        if [tuple(p.shape) for p in _params(alg)] != [tuple(p.shape) for p in _params(a0)]:
            return "teachers with different network shapes"
    return None


def _params(alg) -> list[nn.Parameter]:
    return list(alg.actor.parameters()) + list(alg.critic.parameters())  # the optimizer's order


class BatchedPPO:
    """``act`` and ``update`` for K rsl-rl PPO objects (see the module docstring). Build it after loading
    checkpoints; build a new one whenever the set of teachers being trained changes."""

    def __init__(self, algs):
        why = supported(algs)
        if why is not None:
            raise ValueError(f"BatchedPPO does not support {why}")
        self.algs = list(algs)
        self.K = len(self.algs)
        a0 = self.algs[0]
        per_alg = [_params(a) for a in self.algs]
        n_actor = len(list(a0.actor.parameters()))
        self.params: list[torch.Tensor] = []  # stacked leaves [K, ...], shared with every teacher's parameters
        self.exp_avg: list[torch.Tensor] = []
        self.exp_avg_sq: list[torch.Tensor] = []
        for j in range(len(per_alg[0])):
            stack = torch.stack([ps[j].detach() for ps in per_alg]).clone().requires_grad_(True)
            moments = []
            for name in ("exp_avg", "exp_avg_sq"):
                old = [a.optimizer.state.get(ps[j], {}).get(name) for a, ps in zip(self.algs, per_alg)]
                moments.append(torch.stack([torch.zeros_like(ps[j]) if o is None else o.detach().to(ps[j])
                                            for o, ps in zip(old, per_alg)]))
            self.params.append(stack)
            self.exp_avg.append(moments[0])
            self.exp_avg_sq.append(moments[1])
        # Each teacher's Adam step count (its bias correction). Teachers resumed from checkpoints of different
        # iterations (a kill that landed between two teachers' periodic saves) differ here, and each keeps its own.
        self.steps: list[int] = []
        for k, (a, ps) in enumerate(zip(self.algs, per_alg)):
            own = {int(a.optimizer.state[p]["step"]) if "step" in a.optimizer.state.get(p, {}) else 0 for p in ps}
            if len(own) != 1:
                raise ValueError(f"teacher {k}'s Adam state holds parameters at different step counts {sorted(own)}")
            self.steps.append(own.pop())
        self.actor_params, self.critic_params = self.params[:n_actor], self.params[n_actor:]
        pos = {id(p): j for j, p in enumerate(per_alg[0])}  # MLPModel registers its std before its MLP
        self.actor_layers = self._layers(a0.actor.mlp, [self.params[pos[id(q)]] for q in a0.actor.mlp.parameters()])
        self.critic_layers = self._layers(a0.critic.mlp, [self.params[pos[id(q)]] for q in a0.critic.mlp.parameters()])
        self.std = self.params[pos[id(a0.actor.distribution.std_param)]]
        if len(self.actor_params) != len(list(a0.actor.mlp.parameters())) + 1 or \
                len(self.critic_params) != len(list(a0.critic.mlp.parameters())):
            raise ValueError("actor or critic has parameters outside its MLP and Gaussian std")
        # Re-point each teacher's parameters and Adam state into the stacks (shared storage, no copies); a
        # teacher's step count is one tensor that all its parameters' optimizer states hold.
        self._step_t = [torch.tensor(float(n)) for n in self.steps]
        for k, (a, ps) in enumerate(zip(self.algs, per_alg)):
            for j, p in enumerate(ps):
                p.data = self.params[j].data[k]
                a.optimizer.state[p] = {"step": self._step_t[k], "exp_avg": self.exp_avg[j][k],
                                        "exp_avg_sq": self.exp_avg_sq[j][k]}
        self.std_range = a0.actor.distribution.std_range
        self.device = self.params[0].device

    @staticmethod
    def _layers(mlp: nn.Sequential, stacked: list[torch.Tensor]):
        out, it = [], iter(stacked)
        for layer in mlp:
            out.append((next(it), next(it)) if isinstance(layer, nn.Linear) else layer)  # (weight, bias) | act
        if next(it, None) is not None:
            raise ValueError("MLP parameters do not match its Linear layers")
        return out

    @staticmethod
    def _mlp(layers, x: torch.Tensor) -> torch.Tensor:
        for layer in layers:
            if isinstance(layer, tuple):
                w, b = layer  # [K, out, in], [K, out]
                x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            else:
                x = layer(x)
        return x

    def _gaussian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actors' Gaussian for inputs [K, B, D]: mean [K, B, A] and the clamped std broadcast to it."""
        mu = self._mlp(self.actor_layers, x)
        return mu, self.std.clamp(self.std_range[0], self.std_range[1]).unsqueeze(1).expand_as(mu)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, observations: list) -> torch.Tensor:
        """rsl-rl's ``PPO.act`` for every teacher: ``obs`` [K, N, D] (the actor's and critic's input),
        ``observations[k]`` what teacher k's storage records (its TensorDict slice). Returns actions [K, N, A]."""
        from torch.distributions import Normal

        mu, sigma = self._gaussian(obs)
        dist = Normal(mu, sigma)
        actions = dist.sample()
        logp = dist.log_prob(actions).sum(-1)
        values = self._mlp(self.critic_layers, obs)
        for k, a in enumerate(self.algs):
            t = a.transition
            t.hidden_states = (a.actor.get_hidden_state(), a.critic.get_hidden_state())
            t.actions, t.values, t.actions_log_prob = actions[k], values[k], logp[k]
            t.distribution_params = (mu[k], sigma[k])
            t.observations = observations[k]
        return actions

    def update(self) -> list[dict[str, float]]:
        """rsl-rl's PPO.update for every teacher at once; returns each teacher's loss dict."""
        from torch.distributions import Normal, kl_divergence

        algs, K = self.algs, self.K
        a0 = algs[0]
        st0 = a0.storage
        T, N = st0.num_transitions_per_env, st0.num_envs
        n_mb = a0.num_mini_batches
        mb = (T * N) // n_mb
        # One permutation per teacher, as each rsl-rl update draws its own.
        idx = torch.stack([torch.randperm(n_mb * mb, requires_grad=False, device=a.storage.device) for a in algs])

        def flat(get):
            return torch.stack([get(a.storage).flatten(0, 1) for a in algs])  # [K, T*N, ...]

        obs = flat(lambda s: torch.cat([s.observations[g] for g in a0.actor.obs_groups], dim=-1))
        actions, values_old, returns = flat(lambda s: s.actions), flat(lambda s: s.values), flat(lambda s: s.returns)
        logp_old, adv = flat(lambda s: s.actions_log_prob), flat(lambda s: s.advantages)
        mu_old, sigma_old = flat(lambda s: s.distribution_params[0]), flat(lambda s: s.distribution_params[1])

        lr = torch.tensor([float(a.learning_rate) for a in algs], device=self.device)
        sums = torch.zeros(K, 3, device=self.device)  # value, surrogate, entropy
        rows = torch.arange(K, device=self.device)[:, None]
        clip, d_kl = a0.clip_param, a0.desired_kl
        adaptive = d_kl is not None and a0.schedule == "adaptive"
        for _ in range(a0.num_learning_epochs):
            for i in range(n_mb):
                bi = idx[:, i * mb:(i + 1) * mb]
                x = obs[rows, bi]
                adv_b = adv[rows, bi].squeeze(-1)
                if a0.normalize_advantage_per_mini_batch:
                    with torch.no_grad():
                        adv_b = (adv_b - adv_b.mean(1, keepdim=True)) / (adv_b.std(1, keepdim=True) + 1e-8)
                mu, sigma = self._gaussian(x)
                dist = Normal(mu, sigma)
                logp = dist.log_prob(actions[rows, bi]).sum(-1)  # [K, B]
                entropy = dist.entropy().sum(-1)
                values = self._mlp(self.critic_layers, x)
                if adaptive:
                    with torch.no_grad():
                        kl = kl_divergence(Normal(mu_old[rows, bi], sigma_old[rows, bi]), Normal(mu, sigma))
                        kl = kl.sum(-1).mean(1)  # [K]
                        lr = torch.where(kl > d_kl * 2.0, torch.clamp(lr / 1.5, min=1e-5),
                                         torch.where((kl < d_kl / 2.0) & (kl > 0.0), torch.clamp(lr * 1.5, max=1e-2), lr))
                ratio = torch.exp(logp - logp_old[rows, bi].squeeze(-1))
                surrogate = torch.max(-adv_b * ratio, -adv_b * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)).mean(1)
                v_old, ret = values_old[rows, bi], returns[rows, bi]
                if a0.use_clipped_value_loss:
                    v_clipped = v_old + (values - v_old).clamp(-clip, clip)
                    value_loss = torch.max((values - ret).pow(2), (v_clipped - ret).pow(2)).mean((1, 2))
                else:
                    value_loss = (ret - values).pow(2).mean((1, 2))
                ent = entropy.mean(1)
                loss = surrogate + a0.value_loss_coef * value_loss - a0.entropy_coef * ent  # [K]: teachers apart
                for p in self.params:
                    p.grad = None
                loss.sum().backward()
                self._clip(self.actor_params, a0.max_grad_norm)
                self._clip(self.critic_params, a0.max_grad_norm)
                self._adam(lr)
                sums += torch.stack([value_loss, surrogate, ent], 1).detach()
        n = a0.num_learning_epochs * n_mb
        means = (sums / n).tolist()  # the update's one host synchronisation
        lrs = lr.tolist()
        out = []
        for k, a in enumerate(algs):
            a.learning_rate = lrs[k]
            for g in a.optimizer.param_groups:
                g["lr"] = lrs[k]
            o = a.storage.observations.flatten(0, 1)
            a.actor.update_normalization(o)
            a.critic.update_normalization(o)
            a.storage.clear()
            out.append({"value": means[k][0], "surrogate": means[k][1], "entropy": means[k][2]})
        return out

    @staticmethod
    @torch.no_grad()
    def _clip(params: list[torch.Tensor], max_norm: float) -> None:
        """nn.utils.clip_grad_norm_ (2-norm), per teacher."""
        K = params[0].shape[0]
        sq = torch.zeros(K, device=params[0].device)
        for p in params:
            sq += p.grad.reshape(K, -1).pow(2).sum(1)
        coef = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for p in params:
            p.grad.mul_(coef.view(K, *([1] * (p.dim() - 1))))

    @torch.no_grad()
    def _adam(self, lr: torch.Tensor) -> None:
        """torch.optim.Adam's update (betas 0.9 / 0.999, eps 1e-8) with each teacher's learning rate and step."""
        b1, b2, eps = 0.9, 0.999, 1e-8
        self.steps = [n + 1 for n in self.steps]
        for t, n in zip(self._step_t, self.steps):
            t.fill_(float(n))
        # bias corrections in double on the host, as torch's Adam computes them, then one copy per step
        bc1 = torch.tensor([1.0 - b1 ** n for n in self.steps], dtype=torch.float64)
        bc2_sqrt = torch.tensor([math.sqrt(1.0 - b2 ** n) for n in self.steps], dtype=torch.float64)
        bc1, bc2_sqrt = bc1.to(self.device, lr.dtype), bc2_sqrt.to(self.device, lr.dtype)
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq):
            g = p.grad
            shape = (-1, *([1] * (p.dim() - 1)))
            m.lerp_(g, 1.0 - b1)
            v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
            denom = (v.sqrt() / bc2_sqrt.view(shape)).add_(eps)
            p.data.sub_((lr / bc1).view(shape) * m / denom)


def compact_state(state):
    """A copy of a PPO ``save()`` dict whose tensors own their memory: a teacher's tensors are views into
    the K-teacher stacks, and ``torch.save`` of a view writes the whole underlying storage."""
    if isinstance(state, torch.Tensor):
        return state.clone()
    if isinstance(state, dict):
        return {k: compact_state(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(compact_state(v) for v in state)
    return state
