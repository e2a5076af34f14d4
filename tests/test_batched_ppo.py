"""The batched K-teacher PPO (act and update) against K rsl-rl PPO objects, on the CPU, tiny sizes."""

import copy

import pytest
import torch
from tensordict import TensorDict

from ugt.teachers.batched import BatchedPPO, compact_state, supported
from ugt.teachers.config import ModelConfig, PPOConfig, TeachConfig
from ugt.teachers.multi import SliceEnv
from ugt.teachers.train import OBS_DIM, runner_cfg

N, STEPS = 6, 4  # worlds per teacher, steps per update


def _algs(k, **ppo):
    from rsl_rl.algorithms import PPO

    cfg = TeachConfig(worlds=N, num_steps_per_env=STEPS, model=ModelConfig(hidden_dims=[32, 16]),
                      ppo=PPOConfig(num_learning_epochs=2, num_mini_batches=3, **ppo), device="cpu")
    obs = TensorDict({"policy": torch.zeros(N, OBS_DIM)}, batch_size=[N])
    out = []
    for i in range(k):
        torch.manual_seed(100 + i)  # different initial weights per teacher
        out.append(PPO.construct_algorithm(obs, SliceEnv(N, "cpu"), copy.deepcopy(runner_cfg(cfg)), "cpu"))
    return out


def _fill(algs, seed):
    """The same rollout data into every teacher set given the same seed (rewards large enough that the
    adaptive KL rule moves the learning rates)."""
    g = torch.Generator().manual_seed(seed)
    for k, alg in enumerate(algs):
        torch.manual_seed(seed * 10 + k)  # act() samples from the global stream
        for _ in range(STEPS):
            obs = TensorDict({"policy": torch.randn(N, OBS_DIM, generator=g)}, batch_size=[N])
            alg.act(obs)
            rew = torch.randn(N, generator=g) * 5.0
            dones = (torch.rand(N, generator=g) < 0.2).long()
            alg.process_env_step(obs, rew, dones, {"time_outs": torch.zeros(N, dtype=torch.bool)})
        alg.compute_returns(TensorDict({"policy": torch.randn(N, OBS_DIM, generator=g)}, batch_size=[N]))


class _randperms:
    def __init__(self, perms):
        self.perms, self.real = list(perms), torch.randperm

    def __enter__(self):
        torch.randperm = lambda n, **kw: self.perms.pop(0).to(kw.get("device") or "cpu")

    def __exit__(self, *exc):
        torch.randperm = self.real
        assert not self.perms, "every teacher drew its permutation"


def _close(a, b, what):
    torch.testing.assert_close(a, b, rtol=2e-4, atol=2e-6, msg=what)


@pytest.mark.parametrize("ppo,head_start", [({}, False), ({}, True),
                                             ({"schedule": "fixed", "use_clipped_value_loss": False,
                                               "entropy_coef": 0.01}, False)])
def test_batched_update_equals_sequential_rsl_rl_updates(ppo, head_start):
    ref = _algs(3, **ppo)
    ours = copy.deepcopy(ref)
    real_randperm = torch.randperm
    if head_start:  # teacher 0 resumed from a later checkpoint than the others: its Adam step count is ahead
        perm = real_randperm(STEPS * N)
        for algs in (ref, ours):
            _fill(algs[:1], 99)
            with _randperms([perm]):
                algs[0].update()
    batched = BatchedPPO(ours)
    for it in range(3):
        _fill(ref, it)
        _fill(ours, it)
        # The same mini-batch order for both: each update's one randperm, handed out in teacher order
        # (rsl-rl's update also draws an unused action sample, which shifts the global stream).
        perms = [real_randperm(STEPS * N) for _ in range(3)]
        with _randperms(perms):
            want = [alg.update() for alg in ref]
        with _randperms(perms):
            got = batched.update()
        for k in range(3):
            for key in ("value", "surrogate", "entropy"):
                assert got[k][key] == pytest.approx(want[k][key], rel=2e-4, abs=1e-6), (it, k, key)
            assert ours[k].learning_rate == pytest.approx(ref[k].learning_rate, rel=1e-6)
            for (name, p), q in zip(ref[k].actor.named_parameters(), ours[k].actor.parameters()):
                _close(q.detach(), p.detach(), f"update {it}, teacher {k}, actor {name}")
            for (name, p), q in zip(ref[k].critic.named_parameters(), ours[k].critic.parameters()):
                _close(q.detach(), p.detach(), f"update {it}, teacher {k}, critic {name}")
    if ppo.get("schedule", "adaptive") == "adaptive":  # the test must exercise the per-teacher schedule
        assert len({round(a.learning_rate, 12) for a in ref}) > 1 or ref[0].learning_rate != 3e-4
    # Adam's state lives in the teachers' optimizers (what their checkpoints save)
    for k in range(3):
        sr, so = ref[k].optimizer.state_dict(), ours[k].optimizer.state_dict()
        assert so["param_groups"][0]["lr"] == pytest.approx(sr["param_groups"][0]["lr"])
        for i, st in sr["state"].items():
            assert float(so["state"][i]["step"]) == float(st["step"]) == 3 * 2 * 3 + (2 * 3 if head_start and k == 0 else 0)
            _close(so["state"][i]["exp_avg"], st["exp_avg"], f"exp_avg {k} {i}")
            _close(so["state"][i]["exp_avg_sq"], st["exp_avg_sq"], f"exp_avg_sq {k} {i}")


def test_batched_act_fills_each_teachers_transition_like_rsl_rl():
    ref = _algs(3)
    ours = copy.deepcopy(ref)
    batched = BatchedPPO(ours)
    obs = TensorDict({"policy": torch.randn(3 * N, OBS_DIM)}, batch_size=[3 * N])
    slices = [obs[k * N:(k + 1) * N] for k in range(3)]
    with torch.inference_mode():
        acts = batched.act(obs["policy"].view(3, N, -1), slices)
        for k in range(3):
            a = ref[k].act(slices[k])
            t, r = ours[k].transition, ref[k].transition
            assert acts[k].shape == a.shape and torch.equal(t.actions, acts[k])
            _close(t.values, r.values, f"values {k}")
            for p, q in zip(t.distribution_params, r.distribution_params):
                _close(p, q, f"distribution {k}")
            mu, sigma = r.distribution_params  # our log-probabilities of our samples, rsl-rl's formula
            want = torch.distributions.Normal(mu, sigma).log_prob(t.actions).sum(-1)
            _close(t.actions_log_prob, want, f"log prob {k}")
            assert t.observations is slices[k]
            z = (t.actions - mu) / sigma  # samples from the right Gaussian (loose: 144 draws)
            assert abs(z.mean().item()) < 0.3 and 0.7 < z.std().item() < 1.3


def test_checkpoints_hold_one_teacher_and_resume_into_a_new_batch():
    algs = _algs(2)
    batched = BatchedPPO(algs)
    _fill(algs, 0)
    batched.update()
    state = compact_state(algs[1].save())
    for t in state["actor_state_dict"].values():  # one teacher's tensor, not a view of the K-teacher stack
        assert t.untyped_storage().nbytes() == t.numel() * t.element_size()
    fresh = _algs(2)
    for a in fresh:
        a.load(copy.deepcopy(state), None, True)
    again = BatchedPPO(fresh)  # Adam moments and step come from the loaded optimizer state
    assert again.steps == [2 * 3, 2 * 3]
    for p, q in zip(algs[1].actor.parameters(), fresh[0].actor.parameters()):
        assert torch.equal(p.detach(), q.detach())
    _fill(fresh, 1)
    assert all(torch.isfinite(torch.tensor(list(d.values()))).all() for d in again.update())


def test_unsupported_settings_are_named():
    algs = _algs(2)
    algs[1].clip_param = 0.3
    assert supported(algs) == "teachers with different PPO settings"
    with pytest.raises(ValueError, match="does not support teachers with different PPO settings"):
        BatchedPPO(algs)


def test_bench_ppo_update_tool_writes_its_result(tmp_path):
    # The lease's first step (tools/device_session.sh): it must run before it meets a GPU.
    import json
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "p.json"
    tool = Path(__file__).resolve().parents[1] / "tools" / "bench_ppo_update.py"
    subprocess.run([sys.executable, str(tool), "--k", "2", "--worlds", "8", "--steps", "4", "--hidden", "16",
                    "--reps", "1", "--device", "cpu", "--out", str(out)], check=True, capture_output=True)
    r = json.loads(out.read_text())
    assert r["config"]["k"] == 2 and r["sequential_s"] > 0 and r["batched_s"] > 0 and r["card"].startswith("cpu")
