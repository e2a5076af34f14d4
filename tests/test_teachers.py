"""Teachers on the CPU, tiny: PPO runs with finite losses, kill-and-resume, K-at-once, sharding, eval, rollout.

Rollout needs successful episodes, which an untrained teacher never has with the paper's goal (0.3 m
above the table). The tests therefore use an env whose goal is the box's resting position with
success_threshold 0.1: the object is "at the goal" from step 0 unless the hand knocks it away, so
success is trivial and the trimming and counting logic is what is tested.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from ugt import UgtError, stack_versions
from ugt.sim.env import EnvConfig, EnvObject
from ugt.sim.scene import ObjectAsset, resting_pose
from ugt.teachers.config import ModelConfig, PPOConfig, RolloutConfig, TeachConfig

T = 5  # episode length (steps)


def _box(size=0.06, poses=6, seed=0):
    a = ObjectAsset.box(size)
    p = resting_pose(a)
    rng = np.random.default_rng(seed)
    cloud = rng.uniform(-size / 2, size / 2, (128, 3)).astype(np.float32)
    table = []
    for i in range(poses):  # turned about z: same resting height, distinct stored poses
        h = 0.5 * i / poses * np.pi
        table.append(np.concatenate([p[:3], [0.0, 0.0, np.sin(h), np.cos(h)]]))
    return EnvObject(a, cloud, np.asarray(table, np.float32))


def _env_cfg():
    z = float(resting_pose(ObjectAsset.box(0.06))[2])
    return EnvConfig(episode_length=T, goal=(0.0, 0.0, z), reward={"success_threshold": 0.1})


def _cfg(**kw):
    base = dict(worlds=2, iterations=2, num_steps_per_env=4, checkpoint_every=1, keep_checkpoints=5,
                model=ModelConfig(hidden_dims=[16, 16]), ppo=PPOConfig(num_learning_epochs=1, num_mini_batches=1),
                eval_episodes=3, eval_worlds=2, device="cpu", env=_env_cfg())
    base.update(kw)
    return TeachConfig(**base)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One teacher trained 2 iterations uninterrupted (the reference for the resume test)."""
    from ugt.teachers.train import train_teacher

    out = tmp_path_factory.mktemp("teachers")
    s = train_teacher(None, "box", _cfg(), out, env_object=_box())
    return out, s


def test_ppo_iterations_run_with_finite_losses_and_logs(trained):
    out, s = trained
    assert s["iterations"] == 2 and s["iterations_this_run"] == 2 and s["losses_finite"]
    assert set(s["losses"]) >= {"value", "surrogate", "entropy"}
    folder = out / "box"
    done = json.loads((folder / "done.json").read_text())
    assert done["iterations"] == 2 and done["versions"] == stack_versions()  # what it was trained on
    assert sorted(p.name for p in folder.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    assert list(folder.glob("events.out.tfevents*")), "no TensorBoard log"
    assert not list(folder.glob(".*.tmp"))
    state = torch.load(folder / "model_1.pt", weights_only=False)
    assert state["infos"]["completed"] == 2 and state["iter"] == 1
    # a second call over a finished object does nothing
    from ugt.teachers.train import train_teacher

    again = train_teacher(None, "box", _cfg(), out, env_object=_box())
    assert again["skipped"]


def test_kill_and_resume_gives_the_same_iteration_count(trained, tmp_path):
    from ugt.teachers.train import newest_checkpoint, train_teacher

    _, ref = trained
    first = train_teacher(None, "box", _cfg(), tmp_path, env_object=_box(), stop_after=1)  # "killed" after 1
    assert first["iterations"] == 1 and not (tmp_path / "box" / "done.json").exists()
    with pytest.raises(UgtError, match="another 'model' config"):
        train_teacher(None, "box", _cfg(model=ModelConfig(hidden_dims=[8])), tmp_path, env_object=_box())
    second = train_teacher(None, "box", _cfg(), tmp_path, env_object=_box(), require_resume=True)
    assert second["resumed_from"] == 1 and second["iterations_this_run"] == 1
    assert second["iterations"] == ref["iterations"] == 2
    per_it = _cfg().num_steps_per_env * _cfg().worlds  # env_steps counts every run, env_steps_this_run this one
    assert second["env_steps"] == 2 * per_it and second["env_steps_this_run"] == per_it
    assert newest_checkpoint(tmp_path / "box").name == "model_1.pt"
    with pytest.raises(UgtError, match="no checkpoint to resume"):
        train_teacher(None, "other", _cfg(), tmp_path, env_object=_box(), require_resume=True)


def test_shard_by_rank_and_world_size(monkeypatch):
    from ugt.teachers.train import shard

    ids = [f"o{i}" for i in range(7)]
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "3")
    assert shard(ids) == ["o1", "o4"]
    parts = [shard(ids, r, 3) for r in range(3)]
    assert sorted(sum(parts, [])) == sorted(ids) and not set(parts[0]) & set(parts[1])
    with pytest.raises(UgtError, match="not a valid shard"):
        shard(ids, 3, 3)


def test_many_teachers_at_once_keep_their_own_worlds(tmp_path):
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.train import make_actor

    cfg = _cfg(iterations=1, together=2)
    objs = [_box(0.06, seed=0), _box(0.05, seed=1)]
    res = train_teachers_together(None, ["a", "b"], cfg, tmp_path, env_objects=objs, return_algs=True)
    algs = res.pop("_algs")
    for oid in ("a", "b"):
        assert res[oid]["iterations"] == 1 and res[oid]["losses_finite"] and res[oid]["batched_update"]
        assert (tmp_path / oid / "done.json").is_file() and (tmp_path / oid / "model_0.pt").is_file()
        assert json.loads((tmp_path / oid / "done.json").read_text())["versions"] == stack_versions()
        # a checkpoint holds its own teacher only (the batched update's stacks are not saved with it)
        ck = torch.load(tmp_path / oid / "model_0.pt", weights_only=False)
        w = ck["actor_state_dict"]["mlp.0.weight"]
        assert w.untyped_storage().nbytes() == w.numel() * w.element_size()
        assert algs[oid].storage.num_envs == cfg.worlds  # each PPO stores only its own slice
        split = res[oid]["loop_split_s"]  # where the loop's time went: parts of it, each measured
        assert set(split) == {"env_step", "collect_other", "update", "log", "checkpoint"}
        assert split["checkpoint"] > 0  # iteration 0 is saved
        assert all(v >= 0 for v in split.values()) and split["env_step"] > 0 and split["update"] > 0
        # each of the five parts and the total are rounded to 1 ms: their sum may pass the total by 3 ms
        assert sum(split.values()) <= res[oid]["seconds"] + 3e-3 + 1e-9
        # and what the call spent before its loop, which a lease pays on every call
        setup = res[oid]["setup_s"]
        assert set(setup) == {"objects_and_checkpoints", "env_build", "teachers_build_and_load"}
        assert all(v >= 0 for v in setup.values()) and setup["env_build"] > 0
    # same init (seeded) -> different parameters after training on different worlds
    torch.manual_seed(cfg.seed)
    init = make_actor(cfg, "cpu").state_dict()
    pa, pb = (algs[o].get_policy().state_dict() for o in ("a", "b"))
    key = next(k for k in init if k.startswith("mlp") and k.endswith("weight"))
    assert not torch.equal(pa[key], pb[key]) and not torch.equal(pa[key], init[key])
    # checkpoints load like single-teacher ones; a re-run skips finished objects
    again = train_teachers_together(None, ["a", "b"], cfg, tmp_path, env_objects=objs)
    assert again["a"]["skipped"] and again["b"]["skipped"]


def test_a_finished_teacher_acts_while_the_others_train_on(tmp_path):
    # resumed with "a"'s clock already past its budget: only "b" and "c" train, through the batched act and
    # update of that subset, while "a" (finished) drives its worlds with its mean action
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.train import read_done

    objs = [_box(0.06, seed=0), _box(0.05, seed=1), _box(0.055, seed=2)]
    cfg = _cfg(iterations=1000, together=3, max_minutes=10.0)
    train_teachers_together(None, ["a", "b", "c"], cfg, tmp_path, env_objects=objs, stop_after=1)
    ck = tmp_path / "a" / "model_0.pt"
    state = torch.load(ck, weights_only=False)
    state["infos"]["train_seconds"] = 3600.0
    torch.save(state, ck)
    res = train_teachers_together(None, ["a", "b", "c"], cfg, tmp_path, env_objects=objs, stop_after=1,
                                  return_algs=True)
    algs = res.pop("_algs")
    assert [res[o]["iterations"] for o in "abc"] == [1, 2, 2] and res["b"]["batched_update"]
    assert read_done(tmp_path / "a")["stopped_by"] == "max_minutes" and read_done(tmp_path / "b") is None
    assert all(res[o]["losses_finite"] for o in "bc")
    # "b" and "c" kept apart through the subset's act and update: same init, different worlds, different policies
    pb, pc = (algs[o].get_policy().state_dict() for o in "bc")
    key = next(k for k in pb if k.startswith("mlp") and k.endswith("weight"))
    assert not torch.equal(pb[key], pc[key])


def test_time_budget_finishes_teachers_below_their_iterations(tmp_path):
    """teach.max_minutes: the loop stops once a teacher has spent its wall-clock budget (summed over
    resumes); done.json records it, a re-run skips it, and the policy loads as a finished teacher."""
    from ugt.teachers.train import done_enough, load_policy, read_done, train_teachers

    objs = {"a": _box(0.06, seed=0), "b": _box(0.05, seed=1)}
    cfg = _cfg(iterations=1000, together=2, max_minutes=1e-4, tf32=True)  # 6 ms: one lockstep iteration, then stop
    torch.set_float32_matmul_precision("medium")
    try:  # teach.tf32 holds inside the call only: a pipeline's later stages keep their own precision
        res = train_teachers(None, ["a", "b"], cfg, tmp_path, env_objects=objs, log=lambda *_: None)
        assert torch.get_float32_matmul_precision() == "medium"
    finally:
        torch.set_float32_matmul_precision("highest")
    for oid in ("a", "b"):
        d = read_done(tmp_path / oid)
        assert d["stopped_by"] == "max_minutes" and 1 <= d["iterations"] < 1000
        assert d["train_seconds"] >= 60 * cfg.max_minutes and res[oid]["iterations"] == d["iterations"]
        load_policy(tmp_path / oid, "cpu", require_done=True)
    assert all(done_enough(r, cfg) for r in res.values())  # what `ugt teach` counts as finished (exit 0)
    again = train_teachers(None, ["a", "b"], cfg, tmp_path, env_objects=objs, log=lambda *_: None)
    assert all(again[o]["skipped"] and done_enough(again[o], cfg) for o in ("a", "b"))
    # a larger budget resumes from the checkpoint and keeps counting the clock from where it was
    first = read_done(tmp_path / "a")
    more = cfg.model_copy(update={"max_minutes": first["train_seconds"] / 60 + 1e-4})
    res = train_teachers(None, ["a"], more, tmp_path, env_objects=objs, log=lambda *_: None)
    assert res["a"]["resumed_from"] == first["iterations"] and res["a"]["iterations"] > first["iterations"]
    assert res["a"]["train_seconds"] > first["train_seconds"]
    per_it = cfg.num_steps_per_env * cfg.worlds  # env_steps spans train_seconds: every run, not only this one
    assert res["a"]["env_steps"] == res["a"]["iterations"] * per_it
    assert res["a"]["env_steps_this_run"] == (res["a"]["iterations"] - first["iterations"]) * per_it
    # one teacher (together 1) with a budget takes the same lockstep loop
    one = _cfg(iterations=1000, max_minutes=1e-4)
    r = train_teachers(None, ["c"], one, tmp_path, env_objects={"c": _box()}, log=lambda *_: None)
    assert r["c"]["stopped_by"] == "max_minutes" and r["c"]["together"] == 1


@pytest.mark.parametrize("budget_s", [5.5, 9.5, 14.5])
def test_every_budget_stopped_teacher_saves_its_final_checkpoint(tmp_path, monkeypatch, budget_s):
    """A clock that runs on while the other teachers update must not let a teacher stop unsaved: each one
    that stops by its budget leaves a final checkpoint whose clock is past the budget, and done.json."""
    import types

    from ugt.teachers import multi
    from ugt.teachers.train import read_done

    clock = iter(range(10**6))  # every reading of the loop's clock is one second later
    monkeypatch.setattr(multi, "time", types.SimpleNamespace(perf_counter=lambda: float(next(clock))))
    objs = [_box(0.06, seed=0), _box(0.05, seed=1), _box(0.055, seed=2)]
    cfg = _cfg(iterations=1000, together=3, max_minutes=budget_s / 60, checkpoint_every=1000)
    res = multi.train_teachers_together(None, ["a", "b", "c"], cfg, tmp_path, env_objects=objs)
    for oid in ("a", "b", "c"):
        d = read_done(tmp_path / oid)
        assert d is not None and d["stopped_by"] == "max_minutes", oid
        assert d["train_seconds"] >= budget_s and d["iterations"] == res[oid]["iterations"] >= 1


def test_eval_writes_success_rates(trained, tmp_path):
    from ugt.teachers.evaluate import evaluate_teachers

    out, _ = trained
    res_path = tmp_path / "results.json"
    r = evaluate_teachers(None, out, res_path, env_objects={"box": _box()})
    saved = json.loads(res_path.read_text())
    assert saved == r and saved["versions"] == stack_versions()
    e = saved["objects"]["box"]
    assert 0.0 <= e["success_rate"] <= 1.0 and e["episodes"] == 3 and e["checkpoint"] == "model_1.pt"
    assert e["success_rate"] <= e["success_rate_before_guard"] <= e["success_rate"] + e["guard_resets"] / 3
    assert 0.0 <= e["held_rate"] <= e["success_rate"]  # held at the end implies the sticky flag
    assert 0.0 <= saved["mean_success_rate"] <= 1.0
    # why the guard cut episodes short: each cut episode counts under at least one reason
    assert set(e["guard_reasons"]) == {"non_finite", "too_fast", "left_workspace"}
    assert sum(e["guard_reasons"].values()) >= e["guard_resets"]
    assert set(e["guard_object_exits"]) == {"sideways", "below", "above", "inside"}
    assert sum(e["guard_object_exits"].values()) == e["guard_resets"]
    assert 0.0 <= e["contact_fraction"] <= 1.0 and 0.0 <= e["lifted_fraction"] <= 1.0 and e["mean_max_lift_m"] >= 0.0
    # how long at the goal: the episodes that reached it and left it are the successes not held
    assert e["mean_steps_at_goal"] >= 0.0
    assert e["left_goal"] == e["successes"] - round(e["held_rate"] * e["episodes"])
    assert (e["left_goal_last_step_median"] is None) == (e["left_goal"] == 0)


def test_trace_teacher_tells_a_hold_from_a_pass_through_the_goal(trained):
    # tools/trace_teacher.py: per world, the steps at the goal and the object's height; held (at the goal after
    # the last step) agrees with the distance it reports, and the first and last steps at the goal bound the count
    from test_bench_tools import tool

    trace_teacher = tool("trace_teacher")

    out, _ = trained
    rows = trace_teacher.trace(out / "box", _box(), 3, "cpu")
    assert [r["world"] for r in rows] == [0, 1, 2] and [r["pose"] for r in rows] == [0, 1, 2]
    for r in rows:
        assert r["held"] == (r["end_distance_m"] < 0.1)  # _env_cfg's success threshold
        assert not r["held"] or r["success"]
        if r["steps_at_goal"]:
            assert r["first"] <= r["last"] and r["last"] - r["first"] + 1 >= r["steps_at_goal"]
        else:
            assert r["first"] is None and r["last"] is None
        assert list(r["z"]) == [0, T] and r["highest_z"] >= max(r["z"][0], 0.0)
        assert list(r["a_z"]) == [0] and -1.0 <= r["a_z"][0] <= 1.0
        assert trace_teacher.line(r).startswith(f"box (model_1.pt) world {r['world']}")
    # --steps: the heights and a_z at the steps asked for that lie inside the episode, the end always
    rows = trace_teacher.trace(out / "box", _box(), 1, "cpu", steps=(1, 3, 10 * T))
    assert list(rows[0]["z"]) == [1, 3, T] and list(rows[0]["a_z"]) == [1, 3]


def test_student_handover_runs_the_teacher_then_the_student(trained, tmp_path):
    # tools/student_handover.py: block k is the teacher's up to step handovers[k], the student's after; the block
    # handed over at T is the teacher alone, so it must match the teacher traced alone on the same poses
    from test_bench_tools import tool
    from test_distill import TINY, make_encoder, make_store
    from ugt.student.distill import distill
    from ugt.student.train import StudentConfig

    handover, trace_teacher = tool("student_handover"), tool("trace_teacher")
    out, _ = trained
    box = _box()
    make_store(tmp_path / "st", ["box"])
    distill([tmp_path / "st"], {"box": box.cloud}, make_encoder(tmp_path / "enc.pt"), tmp_path / "student",
            StudentConfig(**TINY, steps=2), progress=False)
    rows = handover.run(out / "box", tmp_path / "student", box, 3, [0, 2, T])
    assert [r["handover"] for r in rows] == [0, 2, T] and all(r["worlds"] == 3 for r in rows)
    alone = trace_teacher.trace(out / "box", box, 3, "cpu")
    assert rows[2]["held"] == sum(r["held"] for r in alone) and rows[2]["success"] == sum(r["success"] for r in alone)
    assert rows[2]["mean_steps_at_goal"] == round(np.mean([r["steps_at_goal"] for r in alone]), 2)
    for r in rows:
        assert 0 <= r["held"] <= r["success"] <= 3 and 0.0 <= r["mean_steps_at_goal"] <= T
        assert r["left_goal"] == r["success"] - r["held"]
    # the goal is where the box rests (threshold 0.1): every world is at the goal when handed over at step 2
    assert rows[1]["at_goal_at_handover"] == 3 and rows[2]["at_goal_at_handover"] is None
    assert handover.line(rows[0], T).startswith("handover   0: the student alone: success")
    assert "then the student (3 of 3 at the goal when handed over)" in handover.line(rows[1], T)


def test_hold_takeover_pairs_each_pose_with_a_hold_from_its_first_step_at_the_goal(trained):
    # tools/hold_takeover.py: worlds 0..P-1 follow the teacher, P..2P-1 hold from their first step at the goal;
    # here the box rests at the goal (threshold 0.1), so the hold starts at step 0 and both returns agree
    from test_bench_tools import tool

    hold_takeover = tool("hold_takeover")

    out, _ = trained
    rows = hold_takeover.run(out / "box", _box(), 2, "cpu")
    assert [r["policy"] for r in rows] == ["teacher"] * 2 + ["hold from the goal"] * 2
    assert [r["pose"] for r in rows] == [0, 1, 0, 1]
    for r, partner in zip(rows[:2], rows[2:]):
        assert r["switch_step"] == partner["switch_step"] == 0
        assert partner["return_from_switch"] == partner["return_from_0"]
        from ugt.kernels.rewards import TERM_NAMES

        assert list(partner["terms_after_switch"]) == list(TERM_NAMES)
        # at the goal on every step, so R_s (w_s = 1 within the success threshold) is 1 on every step
        assert partner["terms_after_switch"]["R_s"] == 1.0 and 0.0 <= partner["terms_after_switch"]["f_c"] <= 1.0
        assert partner["held"] and partner["steps_at_goal"] == T
    assert "hold from the goal: switch at step 0" in hold_takeover.line("box", rows[2])


def test_eval_runs_teachers_together_as_it_runs_them_alone(tmp_path):
    """One env, a block of worlds per teacher, each driven by its own teacher: the same episodes and
    counts as evaluating each teacher alone (worlds are independent), with E not a multiple of the block."""
    from ugt.teachers.evaluate import evaluate_teachers
    from ugt.teachers.multi import train_teachers_together

    objs = {"a": _box(0.06, seed=0), "b": _box(0.05, seed=1)}
    train_teachers_together(None, ["a", "b"], _cfg(iterations=1, together=2), tmp_path / "t", env_objects=list(objs.values()))
    both = evaluate_teachers(None, tmp_path / "t", tmp_path / "both.json", env_objects=objs, episodes=3, worlds=2,
                             log=lambda *_: None)
    for oid in ("a", "b"):
        alone = evaluate_teachers(None, tmp_path / "t", tmp_path / f"{oid}.json", objects=[oid], env_objects=objs,
                                  episodes=3, worlds=2, log=lambda *_: None)["objects"][oid]
        assert both["objects"][oid] == alone and alone["episodes"] == 3


def test_trim_rule():
    from ugt.teachers.rollout import trim_length

    hit = np.zeros(200, bool)
    hit[[10, 11, 50, 150]] = True
    assert trim_length(hit, 60) == 71  # first + 60, inclusive
    assert trim_length(hit[:60], 60) == 51  # last success
    assert trim_length(np.zeros(5, bool), 60) == 0


_KILLED_ROLLOUT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_teachers import _box, _rollout_cfg
    from ugt.teachers.rollout import rollout_teachers
    rollout_teachers(None, {teachers!r}, {store!r}, _rollout_cfg(), env_objects={{"box": _box()}}, progress=False)
""")


def _rollout_cfg(**kw):
    base = dict(trajectories_per_object=5, worlds=2, trim_after_success=2, chunk_steps=3 * 2, device="cpu")
    base.update(kw)
    return RolloutConfig(**base)


def test_rollout_keep_held_is_recorded_in_the_store_and_a_resume_under_the_other_rule_is_refused(trained, tmp_path):
    # keep="held" (also at the goal after the last step: the box rests at the goal here, so every episode is
    # held) writes the rule into the store's config, and a store written under one rule never takes the other's
    from ugt.data.store import open_store
    from ugt.teachers.rollout import rollout_teachers

    out, _ = trained
    store = tmp_path / "store"
    summary = rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=2, keep="held"),
                               env_objects={"box": _box()}, progress=False)
    assert summary["box"]["trajectories"] == 2
    assert open_store(store).config["keep"] == "held"
    with pytest.raises(UgtError, match="different config"):
        rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=3), env_objects={"box": _box()},
                         progress=False)
    # the default rule leaves the config as stores written before the option had it
    default = tmp_path / "default"
    rollout_teachers(None, out, default, _rollout_cfg(trajectories_per_object=1), env_objects={"box": _box()},
                     progress=False)
    assert "keep" not in open_store(default).config
    with pytest.raises(ValueError, match="keep"):
        _rollout_cfg(keep="thrown")


def test_rollout_action_noise_applies_noise_and_stores_the_teachers_own_action(trained, tmp_path):
    # rollout.action_noise (DART): the env gets the mean action plus noise, the store the mean action; the next
    # step's previous_action observation shows what was applied
    import torch
    from tensordict import TensorDict

    from ugt.data.store import open_store
    from ugt.sim.env import pose_env
    from ugt.teachers.rollout import rollout_teachers, run_batch
    from ugt.teachers.train import load_policy

    out, _ = trained
    actor, cfg, _ = load_policy(out / "box", "cpu")
    env = pose_env([_box()], [0, 0], cfg.env.model_copy(update={"device": "cpu"}))
    runs = {}
    for noise in (0.0, 0.3):
        env.reset_to([0, 1])
        first = actor(TensorDict({"policy": env.obs_t}, batch_size=[2])).clamp(-1, 1)
        g = torch.Generator().manual_seed(0)
        runs[noise] = run_batch(env, [(slice(0, 2), actor)], 3, record=True, action_noise=noise, generator=g)["arrays"]
        torch.testing.assert_close(runs[noise]["action"][0], first)  # the label is the teacher's own action
    a, b = runs[0.0], runs[0.3]
    torch.testing.assert_close(a["previous_action"][1], a["action"][0])  # no noise: applied = stored
    assert (b["previous_action"][1] - b["action"][0]).abs().max() > 0.05  # noise: applied != stored
    # the store records the noise, and a resume under another noise is refused
    store = tmp_path / "store"
    rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=1, action_noise=0.2),
                     env_objects={"box": _box()}, progress=False)
    assert open_store(store).config["action_noise"] == 0.2
    with pytest.raises(UgtError, match="different config"):
        rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=2), env_objects={"box": _box()},
                         progress=False)
    with pytest.raises(ValueError, match="action_noise"):
        _rollout_cfg(action_noise=-0.1)


class _ConstantPolicy:
    """A policy that always asks for one action (the evaluator's protocol): a stand-in for a student that acts
    in a DAgger rollout, so that what was applied and what was labelled can be told apart."""

    name = "constant"

    def __init__(self, value: float):
        self.value, self.bound = value, 0

    def bind(self, env) -> None:
        self.bound += 1

    def act(self, env):
        return torch.full((env.num_envs, env.num_actions), self.value, device=env.torch_device)

    def describe(self) -> dict:
        return {"kind": "constant", "value": self.value}


def test_dagger_rollout_applies_the_acting_policy_and_stores_the_teachers_labels_whole(trained, tmp_path):
    # ugt rollout --policy: the acting policy's action reaches the env (the next step's previous_action), the
    # teacher's mean action is the stored label, and every episode the guard did not cut is kept whole
    from tensordict import TensorDict

    from ugt.data.store import open_store
    from ugt.sim.env import pose_env
    from ugt.teachers.rollout import rollout_teachers, run_batch
    from ugt.teachers.train import load_policy

    out, _ = trained
    actor, cfg, _ = load_policy(out / "box", "cpu")
    env = pose_env([_box()], [0, 0], cfg.env.model_copy(update={"device": "cpu"}))
    env.reset_to([0, 1])
    first = actor(TensorDict({"policy": env.obs_t}, batch_size=[2])).clamp(-1, 1)
    arrays = run_batch(env, [(slice(0, 2), actor)], 3, record=True, acting=_ConstantPolicy(0.25))["arrays"]
    torch.testing.assert_close(arrays["action"][0], first)  # the label: the teacher's own action
    torch.testing.assert_close(arrays["previous_action"][1], torch.full((2, 24), 0.25))  # applied: the acting one
    env.reset_to([0, 1])  # with noise, the noise goes on the acting policy's action; the label stays the teacher's
    first = actor(TensorDict({"policy": env.obs_t}, batch_size=[2])).clamp(-1, 1)
    noisy = run_batch(env, [(slice(0, 2), actor)], 3, record=True, acting=_ConstantPolicy(0.25), action_noise=0.3,
                      generator=torch.Generator().manual_seed(0))["arrays"]
    torch.testing.assert_close(noisy["action"][0], first)
    expected = (0.25 + 0.3 * torch.randn((2, 24), generator=torch.Generator().manual_seed(0))).clamp(-1, 1)
    torch.testing.assert_close(noisy["previous_action"][1], expected)  # the step-0 draw, on the acting action
    # teacher_mix (DAgger's beta): per world and step the teacher's action is applied with that probability
    for mix in (1.0, 0.5):
        env.reset_to([0, 1])
        first = actor(TensorDict({"policy": env.obs_t}, batch_size=[2])).clamp(-1, 1)
        mixed = run_batch(env, [(slice(0, 2), actor)], 3, record=True, acting=_ConstantPolicy(0.25), teacher_mix=mix,
                          generator=torch.Generator().manual_seed(0))["arrays"]
        teacher = torch.rand((2, 1), generator=torch.Generator().manual_seed(0)) < mix  # the step-0 draw
        applied = torch.where(teacher, first, torch.full_like(first, 0.25))
        torch.testing.assert_close(mixed["previous_action"][1], applied)
        torch.testing.assert_close(mixed["action"][0], first)  # the label: the teacher's, mixed or not
    assert teacher.any() and not teacher.all()  # seed 0 at 0.5: one world each way
    store = tmp_path / "dagger"
    acting = _ConstantPolicy(0.0)
    summary = rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=3), env_objects={"box": _box()},
                               progress=False, acting=(acting, {"policy": "constant:0", "sha256": "abc"}))["box"]
    assert acting.bound == 1 and summary["trajectories"] == 3 and summary["complete"]
    assert 0.0 <= summary["acting_success_rate_run"] <= 1.0 and "success_rate_run" not in summary
    st = open_store(store)
    assert st.config["kind"] == "dagger_rollout" and st.config["acting"] == {"policy": "constant:0", "sha256": "abc"}
    assert "trim_after_success" not in st.config
    assert [ref.length for ref in st.episodes("box")] == [T] * 3  # whole episodes, however they ended
    mixed = rollout_teachers(None, out, tmp_path / "mixed", _rollout_cfg(trajectories_per_object=2, teacher_mix=0.5),
                             env_objects={"box": _box()}, progress=False,
                             acting=(acting, {"policy": "constant:0", "sha256": "abc"}))["box"]
    assert mixed["trajectories"] == 2 and open_store(tmp_path / "mixed").config["teacher_mix"] == 0.5
    # a teacher rollout under the same preset: the teachers act anyway, and the store does not name the mix
    rollout_teachers(None, out, tmp_path / "t", _rollout_cfg(trajectories_per_object=1, teacher_mix=0.5),
                     env_objects={"box": _box()}, progress=False)
    assert open_store(tmp_path / "t").config["kind"] == "teacher_rollout"
    assert "teacher_mix" not in open_store(tmp_path / "t").config
    # a teacher rollout never resumes into a DAgger store (a vision student's DAgger rollout: tests/test_vision_eval.py)
    with pytest.raises(UgtError, match="different config"):
        rollout_teachers(None, out, store, _rollout_cfg(trajectories_per_object=4), env_objects={"box": _box()},
                         progress=False)


def test_rollout_trims_counts_and_resumes_after_a_kill_mid_chunk(trained, tmp_path):
    from ugt.data.store import open_store
    from ugt.teachers.rollout import rollout_teachers
    from ugt.teachers.train import file_sha256

    out, _ = trained
    store = tmp_path / "store"
    # Killed (SIGKILL, no cleanup) after its 3rd trajectory: 2 trajectories of 3 steps fill the first
    # chunk (6 steps), the 3rd sits in the unwritten second chunk.
    env = {**os.environ, "UGT_FAULT_KILL_ROLLOUT_AFTER": "3"}
    script = _KILLED_ROLLOUT.format(tests=os.path.dirname(__file__), teachers=str(out), store=str(store))
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    s = open_store(store)
    assert s.verify() >= 1 and 1 <= s.trajectories < 3  # the chunk in progress was lost, the rest reads
    before = {(e.object_id, e.pose_index) for e in s.episodes()}

    summary = rollout_teachers(None, out, store, _rollout_cfg(), env_objects={"box": _box()}, progress=False)
    assert summary["box"]["trajectories"] == 5 and summary["box"]["complete"]
    s = open_store(store)
    s.verify()
    eps = s.episodes("box")
    pairs = [(e.object_id, e.pose_index) for e in eps]
    assert len(eps) == 5 and len(set(pairs)) == 5 and before <= set(pairs)  # to M, no duplicates
    h = file_sha256(out / "box" / "model_1.pt")
    assert {e.teacher_hash for e in eps} == {h}
    assert set(s.groups) == {"proprioception", "previous_action", "object_state", "hand_object_distance", "time",
                             "action", "object_pose"}
    for ref in eps:
        a = s.read_episode(ref)
        # success from step 0 (the box rests at the goal) -> min(last, 0 + 2) + 1 = 3 steps
        assert ref.length == 3 and a["action"].shape == (3, 24) and a["object_pose"].shape == (3, 7)
        assert np.abs(a["action"]).max() <= 1.0
        np.testing.assert_allclose(a["object_pose"][:, :3], a["object_state"][:, :3], atol=1e-5)
        assert a["time"][0, 0] == 0.0  # episodes start at t = 0
    # M reached: a re-run runs nothing
    again = rollout_teachers(None, out, store, _rollout_cfg(), env_objects={"box": _box()}, progress=False)
    assert again["box"]["new"] == 0 and again["box"]["episodes_run"] == 0


def test_episode_sums_match_rsl_rl_loggers(tmp_path):
    # The lockstep loop's device-side episode bookkeeping gives each teacher's logger what rsl-rl's own
    # Logger.process_env_step would over a window: as many episodes, the same mean return and length; and it
    # writes the window's mean reward terms (what rsl-rl's log makes of per-step extras: the mean of the step
    # means) and success rate at the teacher's iteration. Inactive teachers stay untouched.
    from rsl_rl.utils.logger import Logger

    from ugt.teachers.multi import EpisodeSums

    K, N, T = 3, 4, 40
    active = [0, 2]

    class Scalars:  # stands in for a SummaryWriter: what add_scalar was given
        def __init__(self):
            self.seen = {}

        def add_scalar(self, tag, value, step):
            assert isinstance(value, float), f"{tag}: {type(value)} (a tensor would synchronise)"
            self.seen[tag] = (value, step)

    def loggers(tag):
        out = []
        for k in range(K):
            lg = Logger(log_dir=str(tmp_path / tag / str(k)), cfg={"algorithm": {}}, env_cfg={}, num_envs=N,
                        is_distributed=False, gpu_world_size=1, gpu_global_rank=0, device="cpu")
            lg.git_status_repos = []
            lg.init_logging_writer()
            out.append(lg)
        return out

    ref, got = loggers("ref"), loggers("got")
    for lg in got:
        lg.writer = Scalars()
    sums = EpisodeSums(K, N, "cpu", ["a", "b"])
    g = torch.Generator().manual_seed(0)
    ended = torch.zeros(K)  # what the env's pop_episode_stats counts, per teacher
    for _ in range(T):
        rew = torch.randn(K * N, generator=g)
        dones = (torch.rand(K * N, generator=g) < 0.15).long()
        ended += dones.view(K, N).sum(1)
        terms = torch.randn(K, 2, generator=g)
        for k in active:
            sl = slice(k * N, (k + 1) * N)
            ref[k].process_env_step(rew[sl], dones[sl], {"log": {"/reward/a": terms[k, 0], "/reward/b": terms[k, 1]}})
        sums.step(active, rew, dones, terms)
    sums.flush(got, active, ended, torch.tensor([2, 0, 1]), its=[7, 8, 9])
    for k in active:
        assert 3 < len(ref[k].rewbuffer) < 100 and len(got[k].rewbuffer) == len(ref[k].rewbuffer)
        np.testing.assert_allclose(np.mean(got[k].rewbuffer), np.mean(ref[k].rewbuffer), rtol=1e-5)
        np.testing.assert_allclose(np.mean(got[k].lenbuffer), np.mean(ref[k].lenbuffer), rtol=1e-6)
        seen = got[k].writer.seen
        for name in ("/reward/a", "/reward/b"):
            want = torch.mean(torch.stack([e[name] for e in ref[k].ep_extras])).item()  # rsl-rl's log
            assert seen[name] == (pytest.approx(want, rel=1e-5), [7, 8, 9][k])
        assert seen["/success"] == (pytest.approx([2, 0, 1][k] / len(ref[k].rewbuffer)), [7, 8, 9][k])
        assert not got[k].ep_extras
    assert not got[1].rewbuffer and not got[1].writer.seen
    # the window is spent: the next one starts from zero
    assert not sums.terms.any() and sums.term_steps == 0 and not sums.ended.any()


def test_rollout_does_not_retry_failed_poses(trained, tmp_path):
    # A goal out of reach: every episode fails, the poses are remembered beside the manifest, and a re-run
    # (a resumed pipeline) with the same teacher runs none of them again; deleting the file retries them.
    from ugt.teachers.rollout import FAILED_POSES, rollout_teachers

    out, _ = trained
    store = tmp_path / "store"
    cfg = _rollout_cfg(env=_env_cfg().model_copy(update={"goal": (0.0, 0.0, 1.5)}))
    first = rollout_teachers(None, out, store, cfg, env_objects={"box": _box()}, progress=False, log=lambda m: None)
    assert first["box"]["trajectories"] == 0 and first["box"]["episodes_run"] == 6 == first["box"]["failed_poses"]
    from ugt.teachers.train import file_sha256

    h = file_sha256(out / "box" / "model_1.pt")
    assert json.loads((store / FAILED_POSES).read_text()) == {"box": {"teacher": h, "poses": list(range(6))}}
    again = rollout_teachers(None, out, store, cfg, env_objects={"box": _box()}, progress=False, log=lambda m: None)
    assert again["box"]["episodes_run"] == 0 and not again["box"]["complete"]
    # failures of another checkpoint (a teacher trained on since) do not hold this one back
    (store / FAILED_POSES).write_text(json.dumps({"box": {"teacher": "0" * 64, "poses": list(range(6))}}))
    other = rollout_teachers(None, out, store, cfg, env_objects={"box": _box()}, progress=False, log=lambda m: None)
    assert other["box"]["episodes_run"] == 6
    (store / FAILED_POSES).unlink()
    retry = rollout_teachers(None, out, store, cfg, env_objects={"box": _box()}, progress=False, log=lambda m: None)
    assert retry["box"]["episodes_run"] == 6


class _HostReads:
    """Counts what makes a GPU program wait for its device: torch reads to the host (item, tolist, cpu, numpy,
    bool/int/float of a tensor) and Warp's ``array.numpy`` (on the CPU these cost nothing, but they are
    the same calls)."""

    def __init__(self, monkeypatch):
        import warp as wp
        from torch.overrides import TorchFunctionMode

        T = torch.Tensor
        reads = {T.item, T.tolist, T.cpu, T.numpy, T.__bool__, T.__int__, T.__float__, T.__index__}
        self.n = 0
        outer = self

        class Mode(TorchFunctionMode):
            def __torch_function__(self, func, types, args=(), kwargs=None):
                if func in reads:
                    outer.n += 1
                return func(*args, **(kwargs or {}))

        self.mode = Mode()
        numpy = wp.array.numpy

        def counted(arr):
            outer.n += 1
            return numpy(arr)

        monkeypatch.setattr(wp.array, "numpy", counted)


def test_env_steps_never_wait_for_the_host(tmp_path, monkeypatch):
    # The lockstep loop's host reads are per iteration (the episode flush, the losses, the logs), never per
    # env step: on a GPU each read stalls the launch queue (session 4 read 1 + 2K per step). Counted as
    # calls, so the test runs on the CPU: twice the steps per iteration must cost no extra read.
    from ugt.teachers.multi import train_teachers_together

    objs = [_box(0.06, seed=0), _box(0.05, seed=1)]
    # a first, uncounted run: some libraries read once on their first use (tensordict's softplus bias)
    train_teachers_together(None, ["a", "b"], _cfg(iterations=1, together=2), tmp_path / "warm", env_objects=objs)
    counts = {}
    for steps in (4, 8):
        reads = _HostReads(monkeypatch)
        cfg = _cfg(iterations=2, together=2, num_steps_per_env=steps, checkpoint_every=1000)
        with reads.mode:
            res = train_teachers_together(None, ["a", "b"], cfg, tmp_path / str(steps), env_objects=objs)
        assert all(r["iterations"] == 2 for r in res.values())
        counts[steps] = reads.n
        monkeypatch.undo()
    assert counts[4] == counts[8] > 0, counts


# ---- bad input: one line naming the file or flag, nothing left at the output path

def _copy_teachers(trained, dst):
    import shutil

    out, _ = trained
    shutil.copytree(out, dst)
    return dst


def _damage(folder, what):
    """Damage one file of the teacher folder ``folder`` as ``what`` says; return the damaged file."""
    if what == "config_garbage":
        p = folder / "config.json"
        p.write_bytes(b"\x09\xc7\x52\x72 not json")
    elif what == "config_invalid":
        p = folder / "config.json"
        p.write_text('{"worlds": -1}')
    elif what == "config_list":
        p = folder / "config.json"
        p.write_text("[1, 2]")
    elif what == "ckpt_garbage":
        p = folder / "model_1.pt"
        p.write_bytes(np.random.default_rng(0).bytes(3000))
    elif what == "ckpt_truncated":
        p = folder / "model_1.pt"
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    elif what == "ckpt_not_a_dict":
        p = folder / "model_1.pt"
        torch.save([1, 2, 3], p)
    elif what == "ckpt_misfit":  # weights of another network than config.json describes
        p = folder / "model_1.pt"
        cfg = json.loads((folder / "config.json").read_text())
        cfg["model"]["hidden_dims"] = [8]
        (folder / "config.json").write_text(json.dumps(cfg))
    else:
        raise AssertionError(what)
    return p


DAMAGES = ["config_garbage", "config_invalid", "config_list", "ckpt_garbage", "ckpt_truncated", "ckpt_not_a_dict",
           "ckpt_misfit"]


@pytest.mark.parametrize("what", DAMAGES)
def test_a_damaged_teacher_is_a_one_line_error_in_eval_and_rollout(trained, tmp_path, what):
    from ugt.teachers.evaluate import evaluate_teachers
    from ugt.teachers.rollout import rollout_teachers

    teachers = _copy_teachers(trained, tmp_path / "t")
    bad = _damage(teachers / "box", what)
    res = tmp_path / "res" / "r.json"
    with pytest.raises(UgtError, match="box") as e:
        evaluate_teachers(None, teachers, res, env_objects={"box": _box()}, log=lambda *_: None)
    msg = str(e.value)
    assert str(bad) in msg and "\n" not in msg and "ugt teach" in msg
    assert not res.exists() and not res.parent.exists()
    store = tmp_path / "store"
    with pytest.raises(UgtError) as e:
        rollout_teachers(None, teachers, store, _rollout_cfg(), env_objects={"box": _box()}, progress=False)
    assert str(bad) in str(e.value) and not store.exists()


@pytest.mark.parametrize("what", ["ckpt_garbage", "ckpt_truncated", "ckpt_not_a_dict"])
def test_resuming_from_a_damaged_checkpoint_is_a_one_line_error(trained, tmp_path, what):
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.train import train_teacher

    teachers = _copy_teachers(trained, tmp_path / "t")
    (teachers / "box" / "done.json").unlink()
    bad = _damage(teachers / "box", what)
    before = {p.name: p.read_bytes() for p in (teachers / "box").iterdir() if p.is_file()}
    for call in (lambda: train_teacher(None, "box", _cfg(iterations=3), teachers, env_object=_box()),
                 lambda: train_teachers_together(None, ["box"], _cfg(iterations=3), teachers, env_objects=[_box()])):
        with pytest.raises(UgtError) as e:
            call()
        assert str(bad) in str(e.value) and "delete it" in str(e.value)
        assert {p.name: p.read_bytes() for p in (teachers / "box").iterdir() if p.is_file()} == before


def test_resuming_a_checkpoint_of_another_network_is_a_one_line_error(trained, tmp_path):
    from ugt.teachers.train import train_teacher

    teachers = _copy_teachers(trained, tmp_path / "t")
    for name in ("done.json", "config.json"):  # no config.json to compare with: the weights themselves misfit
        (teachers / "box" / name).unlink()
    with pytest.raises(UgtError, match="do not fit this run") as e:
        train_teacher(None, "box", _cfg(iterations=3, model=ModelConfig(hidden_dims=[8])), teachers,
                      env_object=_box())
    assert str(teachers / "box" / "model_1.pt") in str(e.value)
    assert not (teachers / "box" / "config.json").exists()


def test_teach_eval_cli_damaged_teacher_and_bad_counts(trained, tmp_path, capsys):
    from ugt.cli import main

    out, _ = trained
    teachers = _copy_teachers(trained, tmp_path / "t")
    _damage(teachers / "box", "ckpt_garbage")
    res = tmp_path / "r.json"
    assert main(["teach", "eval", "--library", str(tmp_path / "lib"), "--teachers", str(teachers),
                 "--out", str(res), "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("ugt: error: ")
    assert str(teachers / "box" / "model_1.pt") in err and not res.exists()
    # non-positive counts are errors naming the flag, not the teacher's default (0) or a crash (-2)
    for flag, v in (("--episodes", "-2"), ("--episodes", "0"), ("--worlds", "0"), ("--worlds", "-1")):
        assert main(["teach", "eval", "--library", str(tmp_path / "lib"), "--teachers", str(out),
                     "--out", str(res), "--device", "cpu", flag, v]) == 2
        err = capsys.readouterr().err
        assert f"{flag} {v}" in err and "Traceback" not in err and not res.exists()


def test_eval_rejects_non_positive_episodes_and_worlds(trained, tmp_path):
    from ugt.teachers.evaluate import evaluate_teachers

    out, _ = trained
    res = tmp_path / "r.json"
    for kw, flag in ((dict(episodes=0), "--episodes"), (dict(episodes=-2), "--episodes"), (dict(worlds=0), "--worlds")):
        with pytest.raises(UgtError, match=flag):
            evaluate_teachers(None, out, res, env_objects={"box": _box()}, log=lambda *_: None, **kw)
        assert not res.exists()


@pytest.mark.parametrize("content", ["garbage", "[1, 2]", '{"box": [1]}', '{"box": {"teacher": "x", "poses": "0"}}'])
def test_a_damaged_failed_poses_file_is_a_one_line_error(trained, tmp_path, content):
    from ugt.teachers.rollout import FAILED_POSES, rollout_teachers

    out, _ = trained
    store = tmp_path / "store"
    store.mkdir()
    (store / FAILED_POSES).write_text(content)
    with pytest.raises(UgtError, match="delete it to retry every pose") as e:
        rollout_teachers(None, out, store, _rollout_cfg(), env_objects={"box": _box()}, progress=False)
    assert str(store / FAILED_POSES) in str(e.value)
    assert sorted(p.name for p in store.iterdir()) == [FAILED_POSES]  # no store opened beside it


def test_rollout_with_a_missing_library_leaves_no_store(trained, tmp_path, capsys):
    from ugt.cli import main
    from ugt.teachers.rollout import rollout_teachers

    out, _ = trained
    store = tmp_path / "store"
    with pytest.raises(UgtError, match="nope"):
        rollout_teachers(tmp_path / "nope", out, store, _rollout_cfg(), progress=False)
    assert not store.exists()
    assert main(["rollout", "--library", str(tmp_path / "nope"), "--teachers", str(out), "--store", str(store),
                 "--preset", "smoke", "--device", "cpu"]) == 2
    assert "Traceback" not in capsys.readouterr().err and not store.exists()


@pytest.fixture(scope="module")
def poseless_library(tmp_path_factory):
    """A one-object library (box_000) without poses.json, and a copy whose poses.json lacks the object."""
    from ugt.cli import main

    root = tmp_path_factory.mktemp("libs")
    lib = root / "lib"
    assert main(["assets", "build", "--preset", "tiny", "--out", str(lib), "--limit", "1", "--workers", "1"]) == 0
    ids = [o["id"] for o in json.loads((lib / "library.json").read_text())["objects"]]
    import shutil

    shutil.copytree(lib, root / "lib2")
    (root / "lib2" / "poses.json").write_text(json.dumps(
        {"version": 1, "count": 3, "splits": {"train": [0, 1], "rollout": [1, 2], "eval": [2, 3]}, "objects": {}}))
    return lib, root / "lib2", ids[0]


def test_teach_bad_input_writes_no_teacher_folder(poseless_library, tmp_path, capsys):
    from ugt.cli import main

    lib, lib2, oid = poseless_library
    (tmp_path / "empty").mkdir()
    cases = [
        (["--library", str(tmp_path / "nope"), "--objects", oid], "nope"),
        (["--library", str(tmp_path / "empty"), "--objects", oid], "empty"),
        (["--library", str(lib2), "--objects", "no_such"], "no_such"),
        (["--library", str(lib2), "--objects", oid, "no_such"], "no_such"),  # the second id is checked first too
        (["--library", str(lib), "--objects", oid], "poses"),  # no poses.json
        (["--library", str(lib2), "--objects", oid], "poses"),  # the object has no poses
        (["--library", str(lib2), "--objects", oid, "--device", "nonsense"], "nonsense"),
    ]
    for args, word in cases:
        for extra in ([], ["--together", "2"], ["--max-minutes", "1"]):
            out = tmp_path / "out"
            argv = ["teach", *args, "--out", str(out), "--preset", "smoke", *extra]
            if "--device" not in args:
                argv += ["--device", "cpu"]
            assert main(argv) == 2, argv
            err = capsys.readouterr().err
            assert "Traceback" not in err and word in err.strip().splitlines()[-1], (argv, err)
            assert not out.exists(), (argv, sorted(str(p) for p in out.rglob("*")))


def test_teach_api_checks_objects_and_device_before_writing(tmp_path):
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.train import train_teacher, train_teachers

    with pytest.raises(UgtError, match="no stored train poses"):
        train_teacher(None, "box", _cfg(), tmp_path, env_object=_box(poses=0))
    with pytest.raises(UgtError, match="no stored train poses"):
        train_teachers_together(None, ["a", "b"], _cfg(together=2), tmp_path, env_objects=[_box(), _box(poses=0)])
    with pytest.raises(UgtError, match="unknown device"):
        train_teachers(None, ["box"], _cfg(device="nonsense"), tmp_path, env_objects={"box": _box()},
                       log=lambda *_: None)
    with pytest.raises(UgtError, match="--library"):
        train_teacher(None, "box", _cfg(), tmp_path)
    assert not list(tmp_path.iterdir())


def test_model_activation_is_one_rsl_rl_knows():
    import typing

    from pydantic import ValidationError
    from rsl_rl.utils import resolve_nn_activation

    from ugt.teachers.config import Activation

    with pytest.raises(ValidationError, match="activation"):
        ModelConfig(activation="bogus")
    for name in typing.get_args(Activation):  # every accepted name builds in rsl-rl
        assert isinstance(resolve_nn_activation(name), torch.nn.Module)
        ModelConfig(activation=name)


def _signal_at_step(monkeypatch, n, signum=signal.SIGTERM):
    """The process signals itself during its n-th env step (as a scheduler's TERM or a Ctrl-C would arrive)."""
    from ugt.sim.env import GraspEnv

    step, calls = GraspEnv.step, []

    def step_and_signal(self, actions):
        calls.append(1)
        if len(calls) == n:
            os.kill(os.getpid(), signum)
        return step(self, actions)

    monkeypatch.setattr(GraspEnv, "step", step_and_signal)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_checkpoints_the_iteration_and_the_rerun_resumes(tmp_path, monkeypatch, signum):
    """The lockstep loop (K teachers): a signal mid-iteration lets the iteration finish, saves every teacher
    still training and ends with a one-line error; handlers are restored; the same call resumes from there."""
    from ugt.teachers.multi import train_teachers_together
    from ugt.teachers.stop import TeachingStopped
    from ugt.teachers.train import newest_checkpoint, read_done

    before = signal.getsignal(signum)
    cfg = _cfg(iterations=1000, together=2, checkpoint_every=1000)  # no periodic checkpoint after the first
    objs = [_box(0.06, seed=0), _box(0.05, seed=1)]
    _signal_at_step(monkeypatch, n=cfg.num_steps_per_env + 2, signum=signum)  # inside the second iteration
    name = signal.Signals(signum).name
    with pytest.raises(TeachingStopped, match=f"stopped by {name} with a at 2 iterations, b at 2 iterations; "
                                              "the checkpoints are saved: re-run the same command to resume"):
        train_teachers_together(None, ["a", "b"], cfg, tmp_path, env_objects=objs)
    assert signal.getsignal(signum) is before
    for oid in ("a", "b"):
        ck = newest_checkpoint(tmp_path / oid)
        assert ck.name == "model_1.pt" and torch.load(ck, weights_only=False)["infos"]["completed"] == 2
        assert read_done(tmp_path / oid) is None
    monkeypatch.undo()
    res = train_teachers_together(None, ["a", "b"], _cfg(iterations=3, together=2, checkpoint_every=1000),
                                  tmp_path, env_objects=objs, require_resume=True)
    assert all(res[o]["resumed_from"] == 2 and res[o]["iterations"] == 3 for o in ("a", "b"))
    assert all(read_done(tmp_path / o)["iterations"] == 3 for o in ("a", "b"))
    from ugt.teachers.train import read_calls

    for oid in ("a", "b"):  # both calls' figures survive, not only the finishing call's (done.json)
        calls = read_calls(tmp_path / oid)
        assert [c["iterations_this_run"] for c in calls] == [2, 1]
        assert [c["stopped_by_signal"] for c in calls] == [name, None]
        assert all(c["loop_split_s"]["update"] > 0 and c["lockstep_iterations"] for c in calls)
        assert all(c["setup_s"]["env_build"] > 0 for c in calls)
    with open(tmp_path / "a" / "calls.jsonl", "a") as f:
        f.write('{"iterations_this_run": 4')  # a line torn by a kill is skipped
    assert len(read_calls(tmp_path / "a")) == 2
    from ugt.teachers.train import append_call

    append_call(tmp_path / "a", {"iterations_this_run": 1}, None)  # the next call's record starts a new line
    assert [c["iterations_this_run"] for c in read_calls(tmp_path / "a")] == [2, 1, 1]


def test_a_stop_signal_checkpoints_the_single_teacher_runner_too(tmp_path, monkeypatch):
    """One teacher without a time budget trains through rsl-rl's OnPolicyRunner.learn: the same clean stop."""
    from ugt.teachers.stop import TeachingStopped
    from ugt.teachers.train import newest_checkpoint, read_done, train_teacher

    cfg = _cfg(iterations=5, checkpoint_every=1000)
    _signal_at_step(monkeypatch, n=cfg.num_steps_per_env + 2)
    with pytest.raises(TeachingStopped, match="stopped by SIGTERM with box at 2 iterations"):
        train_teacher(None, "box", cfg, tmp_path, env_object=_box())
    ck = newest_checkpoint(tmp_path / "box")
    state = torch.load(ck, weights_only=False)
    assert ck.name == "model_1.pt" and state["iter"] == 1 and state["infos"]["completed"] == 2
    assert read_done(tmp_path / "box") is None
    monkeypatch.undo()
    again = train_teacher(None, "box", cfg, tmp_path, env_object=_box(), require_resume=True)
    assert again["resumed_from"] == 2 and again["iterations_this_run"] == 3 and again["iterations"] == 5
    # each call's part is on record (calls.jsonl), the stopped one with its signal
    from ugt.teachers.train import read_calls

    calls = read_calls(tmp_path / "box")
    assert [(c["iterations"], c["iterations_this_run"], c["resumed_from"], c["stopped_by_signal"], c["together"])
            for c in calls] == [(2, 2, 0, "SIGTERM", 1), (5, 3, 2, None, 1)]
    assert all(c["seconds"] > 0 and c["device"] == "cpu" for c in calls)


def test_a_second_stop_signal_stops_at_once():
    from ugt.teachers.stop import GracefulStop

    with GracefulStop() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested and stop.name == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_logger_none_writes_no_tensorboard_files_but_every_checkpoint(tmp_path):
    from ugt.teachers.train import read_done, train_teacher

    s = train_teacher(None, "box", _cfg(logger="none"), tmp_path, env_object=_box())
    folder = tmp_path / "box"
    assert s["iterations"] == 2 and read_done(folder)["iterations"] == 2
    assert sorted(p.name for p in folder.glob("model_*.pt")) == ["model_0.pt", "model_1.pt"]
    assert not list(folder.rglob("events.out.tfevents*"))


def test_a_resumed_call_staggers_episode_starts_too(tmp_path, monkeypatch):
    # rsl-rl's init_at_random_ep_len applies to a fresh run; a resumed call builds a new env whose worlds all sit
    # at step 0, so no episode ends for T steps (session 17's curves: no success for ~12 iterations after the
    # resume). Both training paths stagger at the start of every call.
    import rsl_rl.runners

    from ugt.teachers import multi
    from ugt.teachers.train import train_teacher

    seen = []
    real = multi.stagger_episode_starts

    def spy(env):
        real(env)
        seen.append(env.progress_t.clone())

    monkeypatch.setattr(multi, "stagger_episode_starts", spy)
    cfg = _cfg(iterations=2, together=2, worlds=8)
    objs = [_box(0.06, seed=0), _box(0.05, seed=1)]
    multi.train_teachers_together(None, ["a", "b"], cfg, tmp_path / "multi", env_objects=objs, stop_after=1)
    multi.train_teachers_together(None, ["a", "b"], cfg, tmp_path / "multi", env_objects=objs)
    assert len(seen) == 2 and all(int((p > 0).sum()) > 0 and int(p.max()) < T for p in seen)

    flags = []
    learn = rsl_rl.runners.OnPolicyRunner.learn

    def record(self, n, init_at_random_ep_len=False):
        flags.append(init_at_random_ep_len)
        return learn(self, n, init_at_random_ep_len=init_at_random_ep_len)

    monkeypatch.setattr(rsl_rl.runners.OnPolicyRunner, "learn", record)
    train_teacher(None, "box", _cfg(), tmp_path / "one", env_object=_box(), stop_after=1)
    train_teacher(None, "box", _cfg(), tmp_path / "one", env_object=_box(), require_resume=True)
    assert flags == [True, True]


def test_object_exit_names_the_bound_a_guard_cut_object_was_nearest():
    from ugt.teachers.evaluate import object_exit

    pos = [[0.95, 0.1, 0.7], [0.0, -0.9, 0.7], [0.1, 0.0, 0.05], [0.0, 0.0, 2.5], [0.0, 0.0, 0.9], [0.5, 0.0, 2.59]]
    assert object_exit(pos, 1.0, 0.6) == ["sideways", "sideways", "below", "above", "inside", "above"]
    # within 0.35 m of a bound (one step at 20 m/s) counts as crossing it; farther in, the object stayed inside
    assert object_exit([[0.7, 0.0, 0.9], [0.6, 0.0, 0.9]], 1.0, 0.6) == ["sideways", "inside"]
    assert object_exit(np.zeros((0, 3)), 1.0, 0.6) == []


def test_run_batch_records_where_the_object_was_before_the_guard_cut_it():
    # an object shot straight up at 15 m/s (under the 20 m/s speed bound) leaves the workspace through its top
    # (z = 0.6 + 2 m) in about 9 steps; run_batch keeps its position from the step before the reset
    from ugt.sim.env import pose_env
    from ugt.teachers.evaluate import object_exit
    from ugt.teachers.rollout import run_batch

    env = pose_env([_box()], [0, 0], _env_cfg().model_copy(update={"episode_length": 30}))
    env.reset_to([0, 1])
    sc = env.scene
    qd = sc.state_0.joint_qd.numpy()
    qd[sc._obj_dof.numpy()[0] + 2] = 15.0  # world 0's object: free-joint linear z velocity
    sc.state_0.joint_qd.assign(qd)
    zero = [(slice(0, 2), lambda td: torch.zeros(td.batch_size[0], 24))]
    r = run_batch(env, zero, 30)
    pos = r["guard_object_pos"].cpu().numpy()
    assert bool(r["broken"][0]) and not bool(r["broken"][1]) and int(r["guard_flags"][0]) & 4
    assert 2.6 - 0.35 < pos[0, 2] <= 2.6 and np.isnan(pos[1]).all()
    assert object_exit(pos[:1], 1.0, 0.6) == ["above"]


def test_freeze_time_holds_the_time_group_from_its_step_on_and_leaves_the_rest():
    # tools/trace_teacher.py --freeze-time: the actor sees step F's 29 time columns from step F on
    import torch
    from tensordict import TensorDict
    from test_bench_tools import tool

    from ugt.kernels.observations import TEACHER_DIM, TEACHER_LAYOUT

    a, n = TEACHER_LAYOUT["time"]
    seen = []
    frozen = tool("trace_teacher").freeze_time(lambda td: seen.append(td["policy"].clone()) or td["policy"][:, :1], 2)
    for t in range(5):
        obs = torch.full((3, TEACHER_DIM), float(t))
        td = TensorDict({"policy": obs}, batch_size=[3])
        frozen(td)
        assert torch.equal(td["policy"], obs) and (obs == t).all()  # the caller's observation is not touched
    for t, o in enumerate(seen):
        assert (o[:, a:a + n] == min(t, 2)).all()  # steps 0, 1 true; 2, 3, 4 held at step 2's
        assert (o[:, :a] == t).all() and (o[:, a + n:] == t).all()
