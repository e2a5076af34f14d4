"""The benchmark tools' own logic that runs without a GPU: bench_env's kernel-by-module attribution and memory
reading, session_results' teacher and student rates."""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from ugt import stack_versions

pytest.importorskip("warp")
mujoco_warp = pytest.importorskip("mujoco_warp")

ROOT = Path(__file__).resolve().parents[1]


def tool(name: str):
    """The module tools/<name>.py (the tools are scripts, not a package)."""
    import importlib

    sys.path.insert(0, str(ROOT / "tools"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)


@pytest.fixture(scope="module")
def bench_env():
    return tool("bench_env")


def session_tarball(root: Path, tgz: Path) -> Path:
    """A lease's session.tar.gz as device_session.sh packs it: root's results/ and logs/."""
    import tarfile

    with tarfile.open(tgz, "w:gz") as tf:
        tf.add(root / "results", "results")
        tf.add(root / "logs", "logs")
    return tgz


def test_kernel_records_are_attributed_to_the_module_that_defines_them(bench_env):
    # Warp's timing names a kernel "forward kernel <qualified name>_<module hash>"; the qualified name of a
    # kernel built inside a factory function is "<factory>__locals__<kernel>", and only the factory is a
    # module attribute.
    from mujoco_warp._src import solver  # loaded by the env in a real run

    import ugt.kernels.distance as distance
    import ugt.sim.physics as physics

    owners = bench_env.kernel_owners()
    ours = next(v for v in vars(distance).values()  # a wp.Kernel defined there (not imported from elsewhere)
                if hasattr(v, "key") and hasattr(v, "adj") and v.func.__module__ == distance.__name__)
    guard = physics.guard_worlds
    cases = {
        f"forward kernel {ours.key}_1a2b3c4d": ("ugt.kernels.distance", ours.key),
        f"forward kernel {guard.key}_0123456789abcdef": ("ugt.sim.physics", guard.key),
        "forward kernel _linesearch_iterative_kernel__locals__kernel_deadbee": (
            "mujoco_warp._src.solver", "_linesearch_iterative_kernel__locals__kernel"),
        "forward kernel not_a_known_function_abcdef12": ("other", "not_a_known_function"),
    }
    assert callable(solver._linesearch_iterative_kernel)  # the factory the third case names
    for name, expect in cases.items():
        assert bench_env.kernel_stage(name, owners) == expect, name
    # a kernel name that merely ends in a short hex-looking word keeps it (hashes are 7+ hex digits)
    assert bench_env.kernel_stage("forward kernel apply_face", owners)[1] == "apply_face"


def test_env_kernels_share_counts_only_the_kernels_the_physics_alone_does_not_launch(bench_env):
    # ugt.sim.physics (actions, guard) is part of Scene.step, which the physics alone runs too; ugt.kernels.* is not
    by_module = {"mujoco_warp._src.solver": 30.0, "ugt.sim.physics": 2.0, "ugt.kernels.distance": 4.0,
                 "ugt.kernels.rewards": 2.0, "other": 2.0}
    assert bench_env.env_kernels_share(by_module, 2) == {"env_kernels_ms_per_step": 3.0,
                                                         "env_kernels_over_physics": round(6 / 34, 4)}
    assert bench_env.env_kernels_share({"ugt.kernels.distance": 1.0}, 1)["env_kernels_over_physics"] is None


def test_cuda_kernels_are_split_into_warp_torch_and_memory_by_name(bench_env):
    # CUPTI's names: Warp's generated kernels, torch's own, and the driver's copies and fills
    names = {"obs_kernel_a1b2c3d4_cuda_kernel_forward": "warp", "_JTDACJ_sparse_e5f6_cuda_kernel_forward": "warp",
             "adj_foo_cuda_kernel_backward": "warp", "Memcpy DtoD (Device -> Device)": "memory",
             "Memset (Device)": "memory",
             "void at::native::vectorized_elementwise_kernel<4, at::native::FillFunctor<int>>(int, ...)": "torch",
             "void at::native::reduce_kernel<512, 1, at::native::ReduceOp<long, ...>>(...)": "torch",
             "sm90_xmma_gemm_bf16bf16_bf16f32": "torch"}
    for name, src in names.items():
        assert bench_env.kernel_source(name) == src, name
    split = bench_env.split_by_source([("k_cuda_kernel_forward", 300.0, 2), ("elementwise_kernel", 50.0, 5),
                                       ("reduce_kernel", 25.0, 1), ("Memset (Device)", 4.0, 3)])
    assert {k: v["launches"] for k, v in split.items()} == {"warp": 2, "torch": 6, "memory": 3}
    assert {k: v["ms"] for k, v in split.items()} == pytest.approx({"warp": 0.3, "torch": 0.075, "memory": 0.004})


def test_a_failed_optional_measurement_is_named_and_keeps_the_case(bench_env):
    assert bench_env._measured_or_error("profile", lambda n: {"steps": n}, 3) == {"profile": {"steps": 3}}

    def broken(n):
        raise RuntimeError("CUPTI unavailable")

    assert bench_env._measured_or_error("env_over_physics_split", broken, 3) == {
        "env_over_physics_split_error": "RuntimeError: CUPTI unavailable"}


def test_the_env_over_physics_split_is_none_off_cuda(bench_env):
    assert bench_env.cuda_kernel_split(lambda a: None, lambda i: None, 2) is None


def test_gpu_memory_is_none_off_the_gpu(bench_env):
    assert bench_env._gpu_used_mb("cpu") is None


def test_teacher_rate_divides_like_by_like():
    # a teacher resumed over two calls: all its env steps over all its training time (teachers.json of session 4
    # had divided the last call's steps by both calls' time); the single-teacher loop has only this run's clock
    _teacher_rate = tool("session_results")._teacher_rate
    both = {"env_steps": 5_177_344, "env_steps_this_run": 2_539_520, "train_seconds": 661.5, "seconds": 330.0}
    assert _teacher_rate(both) == round(5_177_344 / 661.5, 1)
    assert _teacher_rate({"env_steps": 300, "env_steps_this_run": 100, "seconds": 2.0}) == 50.0
    assert _teacher_rate({"env_steps": 0, "seconds": 2.0}) is None and _teacher_rate({}) is None


def test_teacher_curves_keep_the_later_value_of_a_resumed_iteration_and_thin_long_runs(tmp_path, monkeypatch):
    from torch.utils.tensorboard import SummaryWriter

    session_results = tool("session_results")
    monkeypatch.setattr(session_results, "CURVE_POINTS", 10)
    first = SummaryWriter(str(tmp_path / "teachers" / "box_000"))  # a run cut at iteration 30 ...
    for it in range(30):
        first.add_scalar("/success", 0.0, it)
    first.close()
    again = SummaryWriter(str(tmp_path / "teachers" / "box_000"))  # ... resumed from its checkpoint at 25
    for it in range(25, 45):
        again.add_scalar("/success", it / 100, it)
        again.add_scalar("Train/mean_reward", float(it), it)
    again.close()
    short = SummaryWriter(str(tmp_path / "teachers" / "mug_000"))
    for it in range(3):
        short.add_scalar("/success", 0.5, it)
    short.close()
    (tmp_path / "teachers" / "empty").mkdir()

    c = session_results.teacher_curves(tmp_path / "teachers", "card", "2026-12-18")
    assert set(c["teachers"]) == {"box_000", "mug_000"}  # a folder without curves is left out
    box = c["teachers"]["box_000"]["/success"]
    assert box["iteration"] == list(range(0, 45, 5)) + [44]  # 45 iterations thinned to every 5th, plus the last
    assert box["value"][box["iteration"].index(25)] == 0.25  # the resumed run's value, not the first run's 0
    assert box["value"][-1] == 0.44
    assert c["teachers"]["mug_000"]["/success"] == {"iteration": [0, 1, 2], "value": [0.5, 0.5, 0.5]}
    assert "Train/mean_reward" not in c["teachers"]["mug_000"]
    session_results.plot_teacher_curves(c, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").stat().st_size > 1000
    assert session_results.teacher_curves(tmp_path / "none", "card", "d") is None


def test_a_smoke_run_on_the_gpu_becomes_smoke_gpu_json(tmp_path):
    # the files device_session.sh packs for its smoke_gpu step (a lease too short for the demo pipeline)
    import json

    root = tmp_path / "session"
    (root / "logs").mkdir(parents=True)
    (root / "results" / "smoke" / "eval_vision").mkdir(parents=True)
    (root / "results" / "smoke" / "eval").mkdir(parents=True)
    (root / "results" / "card.txt").write_text("NVIDIA H100 80GB HBM3, 81559 MiB, 570.00\n")
    (root / "results" / "host.txt").write_text("AMD EPYC 9654;16 cores;cpu probe (sum of 1e7 ints) 0.150 s\n")
    (root / "logs" / "steps.txt").write_text("smoke_gpu rc=0 141 s\nteach_resume rc=0 31 s\n")
    resumed = [{"object_id": "box_000", "resumed_from": 2, "iterations": 4, "device": "cuda:0"}]
    (root / "results" / "teach_resume_gpu.json").write_text(json.dumps(resumed) + "\n")
    (root / "logs" / "smoke_gpu.log").write_text(
        "=== hand\nstage seconds: hand 1.5, library 0.2, eval 3.0, rollout vision 5.0, eval vision 6.5\nreport: x\n")
    split = {"success": 0.5, "objects": 1, "episodes": 2}
    for folder in ("eval", "eval_vision"):
        (root / "results" / "smoke" / folder / "eval.json").write_text(
            json.dumps({"device": {"type": "cuda", "name": "NVIDIA H100"}, "splits": {"train": split}}))
    tgz = session_tarball(root, tmp_path / "session.tar.gz")
    session_results = tool("session_results")
    out = tmp_path / "docs"
    session_results.main([str(tgz), "--out", str(out)])
    sm = json.loads((out / "smoke_gpu.json").read_text())
    assert sm["card"].startswith("NVIDIA H100") and sm["step"] == [{"rc": 0, "seconds": 141}]
    assert sm["host"] == "AMD EPYC 9654;16 cores;cpu probe (sum of 1e7 ints) 0.150 s"
    assert sm["stage_seconds"] == {"hand": 1.5, "library": 0.2, "eval": 3.0, "rollout vision": 5.0, "eval vision": 6.5}
    assert sm["vision_branch_ran"] and sm["evals"]["eval_vision"]["device"]["type"] == "cuda"
    assert sm["teach_resume"] == {"step": [{"rc": 0, "seconds": 31}], "done": resumed}
    assert not (out / "teachers.json").exists()  # nothing else was in this session


def test_bench_build_times_the_env_with_each_hand_and_finds_its_three_parts(tmp_path):
    # The profile's parts are found by Newton's function and file names: a rename there would leave them out
    # silently, and the ratio would then rest on the total alone.
    bench_build = tool("bench_build")
    import trimesh

    from ugt.assets.hand import write_hand_mjcf
    from ugt.sim.env import EnvObject
    from ugt.sim.scene import ObjectAsset, resting_pose

    box = ObjectAsset.box(0.06)
    mesh = trimesh.util.concatenate([trimesh.Trimesh(v, f) for v, f in box.pieces])
    cloud = trimesh.sample.sample_surface(mesh, 256, seed=0)[0].astype(np.float32)
    objs = [EnvObject(box, cloud, resting_pose(box)[None])]
    hand = write_hand_mjcf(tmp_path / "hand")
    res = bench_build.compare_env_builds(objs, 2, {"same": str(hand)}, repeats=2)
    assert res["worlds"] == 2 and res["repeats"] == 2 and res["tendons_per_world"] == 0
    assert set(res["cprofile_cumulative_s"]) == {"replicate", "finalize", "solver_mujoco_init"}
    assert 0 < res["cprofile_cumulative_s"]["replicate"] <= res["build_s"]
    other = res["hand_same"]
    assert other["hand"] == str(hand) and other["tendons_per_world"] == 0
    assert other["build_ratio"] == round(other["build_s"] / res["build_s"], 3)


def test_teacher_records_carry_the_objects_eval_mass_and_size(tmp_path):
    # teachers.json is built from the run's own files: done.json, config.json, the teach eval and library.json
    import json

    session_results = tool("session_results")
    run = tmp_path / "run"
    (run / "teachers" / "box_000").mkdir(parents=True)
    (run / "teachers" / "mug_000").mkdir()
    (run / "library").mkdir()
    (run / "library" / "library.json").write_text(json.dumps({"objects": [
        {"id": "box_000", "category": "box", "mass": 0.3231, "max_dim": 0.098044},
        {"id": "mug_000", "category": "mug", "mass": 0.16}]}))
    (run / "teachers" / "eval.json").write_text(json.dumps({"objects": {
        "box_000": {"success_rate": 0.75, "episodes": 100, "contact_fraction": 0.4, "success_rate_before_guard": 0.8,
                    "held_rate": 0.25, "mean_steps_at_goal": 41.5, "left_goal": 50, "left_goal_last_step_median": 33.0,
                    "guard_object_exits": {"sideways": 3, "below": 1, "above": 0, "inside": 0}}}}))
    (run / "teachers" / "box_000" / "done.json").write_text(json.dumps(
        {"iterations": 10, "env_steps": 1000, "train_seconds": 20.0, "together": 2, "stopped_by": "iterations",
         "versions": {"newton": "1.8.0"}}))
    (run / "teachers" / "box_000" / "config.json").write_text(json.dumps(
        {"teach": {"worlds": 4, "together": 2, "env": {"scene": {"finger_force_scale": 2.0, "iterations": 6}}}}))
    from ugt.data import TrajectoryWriter

    with TrajectoryWriter(run / "trajectories", {"kind": "teacher_rollout", "trim_after_success": 60},
                          {"action": ((2,), "float32")}) as w:
        for pose, n in enumerate([70, 12]):  # held 60 steps after its first hit; gone from the goal by step 11
            w.add_episode("box_000", pose, {"action": np.zeros((n, 2), np.float32)}, "h")
    out = session_results.teachers(run, "card", "2026-12-18", None, {}, {}, 100)
    box, mug = out["objects"]
    assert box["trajectories"] == 2 and box["trajectory_steps"] == 82
    assert box["trajectory_lengths"] == {"min": 12, "median": 41.0, "max": 70, "left_goal_early": 1}
    assert mug.get("trajectory_lengths") is None  # unfinished: no trajectories
    assert box["object"] == "box_000" and box["category"] == "box" and box["finished"]
    assert box["mass_g"] == 323.1 and box["max_dim_cm"] == 9.8
    assert box["success_rate"] == 0.75 and box["eval_contact_fraction"] == 0.4
    # 0.75 misses 80%, the paper's sticky flag (0.8) makes it; the unfinished mug has neither
    assert out["teachers_at_or_above_0.8"] == 0 and out["teachers_at_or_above_0.8_before_guard"] == 1
    assert box["eval_held_rate"] == 0.25 and out["teachers_held_at_or_above_0.8"] == 0
    assert (box["eval_mean_steps_at_goal"], box["eval_left_goal"], box["eval_left_goal_last_step_median"]) == (41.5, 50, 33.0)
    assert out["eval_guard_object_exits_total"] == {"sideways": 3, "below": 1, "above": 0, "inside": 0}
    assert box["gpu_minutes"] == round(20.0 / 60 / 2, 3) and box["env_steps_per_s"] == 50.0
    assert mug["finished"] is False and mug["mass_g"] == 160.0 and mug["max_dim_cm"] is None
    assert out["teachers"] == 2 and out["teachers_finished"] == 1 and out["config"]["worlds"] == 4
    assert out["config"]["scene"] == {"finger_force_scale": 2.0, "iterations": 6}  # what a PRESET_SET changed shows
    assert out["versions"] == {"newton": "1.8.0"}  # the finished teacher's done.json's


def test_bench_main_reads_the_pipelines_last_stage_seconds_line():
    stage_seconds = tool("bench_main").stage_seconds
    out = ("stage seconds: hand 9.0\n=== eval\nstage seconds: hand 1.5, teach eval 1.8, encoder v 58.0, "
           "eval vision 12.4\nreport: runs/smoke/report.md\n")
    assert stage_seconds(out) == {"hand": 1.5, "teach eval": 1.8, "encoder v": 58.0, "eval vision": 12.4}
    assert stage_seconds("no stages here") == {}


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "tools").glob("*.sh")))
def test_tool_scripts_parse(script):
    """The lease scripts run only at home before a lease or on the GPU machine: a syntax error there would cost
    a lease, so every one must at least parse."""
    import subprocess

    r = subprocess.run(["bash", "-n", str(ROOT / "tools" / script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_session_results_reads_a_rewritten_student_summary_from_its_log(tmp_path):
    # session 16: the third call found the demo student finished and rewrote train.json with loss NaN, 0.2 s
    import json

    session_results = tool("session_results")
    (tmp_path / "train.json").write_text(json.dumps({"step": 1500, "steps": 1500, "resumed_from": 1500,
                                                     "loss": float("nan"), "seconds": 0.197}))
    (tmp_path / "log.csv").write_text("step,loss,l2,lr,grad_norm,samples_per_s,elapsed_s\n"
                                      "1450,0.0052,0.33,0.0001,0.04,29728.1,136.96\n"
                                      "1500,0.0041615,0.30,0.0001,0.06,32575.1,140.10\n")
    tr = session_results._student_train(tmp_path)
    assert tr["loss"] == 0.0041615 and tr["seconds"] == 140.1 and tr["from_log_csv"]
    (tmp_path / "train.json").write_text(json.dumps({"step": 1500, "resumed_from": 0, "loss": 0.004, "seconds": 9.0}))
    assert session_results._student_train(tmp_path) == {"step": 1500, "resumed_from": 0, "loss": 0.004, "seconds": 9.0}


def test_k12_against_k0_is_paired_object_by_object_within_each_split():
    paired_comparison = tool("session_results").paired_comparison
    a = {"a": {"split": "train", "success": 0.9}, "b": {"split": "train", "success": 0.5},
         "c": {"split": "test_unseen_category", "success": 0.3}, "only_k12": {"split": "train", "success": 1.0}}
    b = {"a": {"split": "train", "success": 0.7}, "b": {"split": "train", "success": 0.6},
         "c": {"split": "test_unseen_category", "success": 0.3}}
    out = paired_comparison(a, b)
    assert out["train"] == {"objects": 2, "mean_difference": 0.05, "k12_better": 1, "k0_better": 1, "ties": 0}
    assert out["test_unseen_category"] == {"objects": 1, "mean_difference": 0.0, "k12_better": 0, "k0_better": 0,
                                           "ties": 1}


def test_compare_teacher_curves_counts_teachers_higher_and_lower_within_a_window():
    compare = tool("compare_teacher_curves").compare

    def curves(**vals):  # teacher -> values at iterations 0, 10, 20, 30
        return {"teachers": {k: {"/success": {"iteration": [0, 10, 20, 30], "value": v}} for k, v in vals.items()}}

    a = curves(box=[0, 0.2, 0.4, 0.6], mug=[0.5, 0.5, 0.1, 0.1], cone=[0, 0, 0, 0], only_a=[1, 1, 1, 1])
    b = curves(box=[0, 0.1, 0.2, 0.3], mug=[0.5, 0.5, 0.3, 0.3], cone=[0, 0, 0, 0])
    r = compare(a, b, 20, 40)  # the points at 20 and 30
    assert r["rows"]["box"] == (0.5, 0.25) and r["rows"]["mug"] == (0.1, 0.3)
    assert r["higher_in_a"] == ["box"] and r["lower_in_a"] == ["mug"] and r["level"] == ["cone"]
    assert "only_a" not in r["rows"]  # a teacher in one run only is not compared
    r = compare(a, b, 0, 10)  # the first point only: mug level, box level
    assert r["higher_in_a"] == [] and r["lower_in_a"] == [] and sorted(r["level"]) == ["box", "cone", "mug"]


def test_compare_teacher_curves_reads_gzipped_curves(tmp_path):
    """A run's curves kept as .json.gz (session 26's cut run) compare as the plain file does."""
    import gzip
    import json

    run = {"card": "c", "date": "d", "teachers": {"box": {"/success": {"iteration": [0, 10], "value": [0.1, 0.5]}}}}
    (tmp_path / "a.json.gz").write_bytes(gzip.compress(json.dumps(run).encode()))
    (tmp_path / "b.json").write_text(json.dumps(run))
    tool("compare_teacher_curves").main([str(tmp_path / "a.json.gz"), str(tmp_path / "b.json"), "--out",
                                         str(tmp_path / "t.log")])
    text = (tmp_path / "t.log").read_text()
    assert "box" in text and "level (within 0.0005): 1" in text


def test_extra_student_seeds_are_compared_seed_by_seed_and_over_the_seeds(tmp_path):
    # device_session's STUDENT_SEEDS: eval_seed<N>/ and eval_k0_seed<N>/ beside eval/ and eval_k0/
    import json

    session_results = tool("session_results")
    run = tmp_path / "run"

    def write_eval(folder, rates):  # rates: {object: success}; objects a, b train, c test_seen_category
        split = {"a": "train", "b": "train", "c": "test_seen_category"}
        objects = {o: {"split": split[o], "category": o, "success": r, "episodes": 10} for o, r in rates.items()}
        splits = {}
        for s_ in ("train", "test_seen_category", "test_unseen_category"):
            rs = [r for o, r in rates.items() if split[o] == s_]
            splits[s_] = {"success": sum(rs) / len(rs) if rs else None, "objects": len(rs)}
        (run / folder).mkdir(parents=True)
        (run / folder / "eval.json").write_text(json.dumps({
            "splits": splits, "objects": objects, "sizes": {}, "timing": {}, "device": "cpu",
            "policy": {"parameters": 1, "step": 2}}))

    write_eval("eval", {"a": 0.9, "b": 0.5, "c": 0.4})
    write_eval("eval_k0", {"a": 0.7, "b": 0.6, "c": 0.4})
    write_eval("eval_seed1", {"a": 0.8, "b": 0.7, "c": 0.2})
    write_eval("eval_k0_seed1", {"a": 0.6, "b": 0.6, "c": 0.5})
    (run / "eval_seed_x").mkdir()  # not a seed folder
    out = session_results.eval_demo(run, "card", "2026-12-22")
    assert set(out["students"]) == {"K=12", "K=0", "K=12 seed 1", "K=0 seed 1"}
    by = out["k12_vs_k0_by_seed"]
    assert set(by) == {"seed 0", "seed 1"}
    assert by["seed 1"]["train"] == {"objects": 2, "mean_difference": 0.15, "k12_better": 2, "k0_better": 0, "ties": 0}
    over = out["k12_vs_k0_over_seeds"]
    tr, seen = over["train"], over["test_seen_category"]
    assert tr["seeds"] == 2 and tr["k12_success"]["per_seed"] == [0.7, 0.75] and tr["k0_success"]["mean"] == 0.625
    # object a: (0.2 + 0.2) / 2, b: (-0.1 + 0.1) / 2 -> one win for K = 12, one tie
    assert tr["mean_difference"] == 0.1 and (tr["k12_better"], tr["k0_better"], tr["ties"]) == (1, 0, 1)
    assert seen["mean_difference"] == -0.15 and seen["k0_better"] == 1 and seen["k12_success"]["range"] == [0.2, 0.4]
    assert "test_unseen_category" not in over  # no objects there
    # one seed only: no seed summary
    for f in ("eval_seed1", "eval_k0_seed1"):
        (run / f / "eval.json").unlink()
        (run / f).rmdir()
    assert "k12_vs_k0_over_seeds" not in session_results.eval_demo(run, "card", "2026-12-22")


def test_a_lease_eval_without_teachers_is_set_beside_the_lease_teach_eval(tmp_path):
    # leases before session 24 ran `ugt eval` without --teachers: session_results computes the comparison from
    # the packed teachers/eval.json and the manifest of the store named in the student's distill.json
    import json

    session_results = tool("session_results")
    run = tmp_path / "run"
    for d in ("eval", "student", "teachers", "trajectories"):
        (run / d).mkdir(parents=True)
    objects = {"a": {"split": "train", "success": 1.0, "held": 0.2, "mean_steps_at_goal": 50.0},
               "b": {"split": "train", "success": 0.5, "held": 0.0, "mean_steps_at_goal": 5.0},
               "c": {"split": "test_seen_category", "success": 0.3, "held": 0.0, "mean_steps_at_goal": 1.0}}
    (run / "eval" / "eval.json").write_text(json.dumps({"splits": {}, "objects": objects, "sizes": {}, "timing": {},
                                                        "device": "cpu", "policy": {}}))
    (run / "teachers" / "eval.json").write_text(json.dumps({"objects": {
        "a": {"success_rate": 1.0, "held_rate": 0.8, "mean_steps_at_goal": 150.0, "teacher_hash": "ha"},
        "b": {"success_rate": 1.0, "held_rate": 0.0, "mean_steps_at_goal": 10.0, "teacher_hash": "hb"}}}))
    (run / "student" / "distill.json").write_text(json.dumps({"stores": ["/tmp/ugtw/run/trajectories"]}))
    from test_distill import make_store

    (run / "trajectories").rmdir()
    make_store(run / "trajectories", ["a", "b"], teachers={"a": "ha", "b": "old"})
    vs = session_results.eval_demo(run, "card", "2026-12-24")["students"]["K=12"]["against_teachers"]
    assert vs["objects"] == 2 and vs["other_checkpoint"] == ["b"] and vs["computed_by"] == "tools/session_results.py"
    assert vs["means"]["held"] == {"teacher": 0.4, "student": 0.1, "student_share": 0.25}
    assert vs["means"]["success"]["student_share"] == 0.75


def test_the_dagger_baseline_is_a_student_of_eval_demo_and_compared_with_k12(tmp_path):
    # device_session's dagger step: eval_dagger/ beside eval/, and dagger/dagger.json's record of the training call
    import json

    session_results = tool("session_results")
    run = tmp_path / "run"
    for folder, rates in (("eval", {"a": 0.9, "b": 0.5}), ("eval_dagger", {"a": 0.6, "b": 0.5})):
        (run / folder).mkdir(parents=True)
        objects = {o: {"split": "train", "success": r, "held": 0.0, "episodes": 10} for o, r in rates.items()}
        (run / folder / "eval.json").write_text(json.dumps({
            "splits": {"train": {"success": sum(rates.values()) / 2, "held": 0.0, "objects": 2}}, "objects": objects,
            "sizes": {}, "timing": {}, "device": "cpu", "policy": {"kind": folder},
            **({"versions": {"newton": "1.8.0"}, "config": {"env": {"scene": {"iterations": 6}}}}
               if folder == "eval" else {})}))  # an eval.json from before session 32 has neither
    (run / "dagger").mkdir()
    (run / "dagger" / "dagger.json").write_text(json.dumps({"config": {}, "last_run": {
        "iterations": 300, "resumed_from": 0, "behavior": 0.02, "seconds": 150.0, "device": "cuda:0",
        "env_steps": 22118400, "worlds": 3072}}))
    out = session_results.eval_demo(run, "card", "2026-12-24")
    assert out["students"]["K=12"]["versions"] == {"newton": "1.8.0"} and out["students"]["DAgger"]["versions"] is None
    assert out["students"]["K=12"]["scene"] == {"iterations": 6} and out["students"]["DAgger"]["scene"] is None
    assert out["students"]["DAgger"]["train"] == {"steps": 300, "loss": 0.02, "seconds": 150.0, "device": "cuda:0",
                                                  "world_size": 1, "env_steps": 22118400, "worlds": 3072}
    last = json.loads((run / "dagger" / "dagger.json").read_text())
    last["last_run"]["resumed_from"] = 200  # a resumed last call: its seconds are not the run's
    (run / "dagger" / "dagger.json").write_text(json.dumps(last))
    tr = session_results.eval_demo(run, "card", "2026-12-24")["students"]["DAgger"]["train"]
    assert tr["steps"] == 300 and tr["seconds"] is None and tr["env_steps"] is None
    cmp = out["dagger_vs_k12"]
    assert cmp["success"]["train"] == {"objects": 2, "mean_difference": 0.15, "k12_better": 1, "dagger_better": 0,
                                       "ties": 1}
    assert cmp["held"]["train"] == {"k12": 0.0, "dagger": 0.0} and "online" in cmp["what"]


def test_constraint_rows_counts_each_worlds_contacts_and_rows():
    # a box resting on the table in each of two worlds (it touches the table) under random actions
    import torch

    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset, resting_pose

    cr = tool("constraint_rows")
    box = ObjectAsset.box(0.06)
    cloud = np.random.default_rng(0).uniform(-0.03, 0.03, (64, 3)).astype(np.float32)
    env = GraspEnv([EnvObject(box, cloud, resting_pose(box)[None])], [0, 0],
                   EnvConfig(episode_length=4, device="cpu", seed=0))
    env.reset_to(np.zeros(2, dtype=int))
    env.step(torch.zeros(2, env.num_actions))
    contacts, rows = cr._counts(env)
    d = env.scene.solver.mjw_data
    assert contacts.shape == rows.shape == (2,) and contacts.sum() == int(d.nacon.numpy()[0])
    assert (contacts >= 1).all()  # the box on the table
    assert (rows >= 3 * contacts).all()  # an elliptic contact of condim >= 3 takes at least 3 rows
    r = cr.count_steps(env, 3)
    assert r["worlds"] == 2 and r["steps"] == 3 and r["successes"] is None
    assert 1 <= r["contacts_max"] and r["contacts_mean"] <= r["contacts_max"] <= r["rows_max"]
    assert r["nconmax"] == env.scene.cfg.nconmax and r["overflow_world_steps"] == 0


def test_low_object_grasp_refuses_unknown_cases_and_bad_densities(monkeypatch, capsys, tmp_path):
    low = tool("low_object_grasp")
    for argv, words in ((["--cases", "teapot"], "names none of"), (["--densities", "0"], "must be positive"),
                        (["--finger-force-scale", "-1"], "must be positive"),
                        (["--solver", "6"], "ITER/LS pairs"), (["--solver", "6/x"], "ITER/LS pairs"),
                        (["--solver", "0/3"], "ITER/LS pairs")):
        monkeypatch.setattr(sys, "argv", ["low_object_grasp.py", "--out", str(tmp_path / "x.log"), *argv])
        with pytest.raises(SystemExit):
            low.main()
        assert words in capsys.readouterr().err
    assert not (tmp_path / "x.log").exists()


def test_hand_aperture_bound_holds_for_random_joint_angles(tmp_path, monkeypatch):
    """The search's widest thumb-tip-to-fingertip distance is no less than any distance at random angles within
    the limits (it is a maximum), and the log names each fingertip."""
    import mujoco

    ap = tool("hand_aperture")
    from ugt.assets.hand import write_hand_mjcf

    model = mujoco.MjModel.from_xml_path(str(write_hand_mjcf(tmp_path / "hand", visual_meshes=False)))
    data = mujoco.MjData(model)
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    rng = np.random.default_rng(1)
    best, q = ap.widest(model, data, lo, hi, 1, 200, rng)
    assert np.all(q >= lo) and np.all(q <= hi)
    assert best == pytest.approx(ap.tip_distances(model, data, q)[1])
    others = [ap.tip_distances(model, data, lo + (hi - lo) * rng.random(lo.size))[1] for _ in range(200)]
    assert best >= max(others) and 0.05 < best < 0.5
    # the narrowest horizontal width: a 10 x 4 x 2 cm box's cloud flat (4 cm) and stood on its 4 cm side (2 cm)
    box = np.random.default_rng(0).uniform(-0.5, 0.5, (2000, 3)) * [0.10, 0.04, 0.02]
    s45 = np.sqrt(0.5)
    widths = ap.narrowest_widths(box, np.array([[0, 0, 0.6, 0, 0, 0, 1], [0, 0, 0.6, s45, 0, 0, s45]]))
    assert widths == pytest.approx([0.04, 0.02], abs=1e-3)
    monkeypatch.syspath_prepend(str(ROOT / "tools"))  # its log helper, as when run as a script
    ap.main(["--draws", "20", "--out", str(tmp_path / "a.log")])
    text = (tmp_path / "a.log").read_text()
    assert all(f"thumb tip to {t[2:]}" in text for t in ap.TIPS)


def test_solver_loop_is_the_most_over_worlds_per_step(bench_env):
    # a GPU step repeats the solver's iteration until its slowest world converges: the loop count of a step is the
    # most over worlds, beside the per-world figures
    niters = [np.array([1, 3, 2]), np.array([2, 2, 8]), np.array([8, 1, 1])]
    s = bench_env.solver_loop(niters, cap=8)
    flat = np.concatenate(niters)
    assert s["steps"] == 3 and s["cap"] == 8 and s["loop_max"] == 8
    assert s["loop_mean"] == round((3 + 8 + 8) / 3, 2) and s["world_mean"] == round(float(flat.mean()), 2)
    assert s["world_p99"] == round(float(np.percentile(flat, 99)), 1) and s["world_steps_at_cap"] == round(2 / 9, 5)


def test_physics_alone_resets_the_worlds_the_guard_flagged_and_only_those(bench_env):
    # bench_env's physics-alone loop must see the env's states: a flagged world goes back to its start, as the
    # env's reset pass puts it, and the others step on
    import torch
    import trimesh

    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset, resting_pose

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(256, seed=0).astype(np.float32)
    env = GraspEnv([EnvObject(box, cloud, resting_pose(box)[None])], [0, 0], EnvConfig(episode_length=60, device="cpu"))
    env.reset()
    start = env.scene.palm_pose().copy()
    step, push = bench_env.physics_step(env), torch.full((2, 24), 0.5)
    for _ in range(3):
        step(push)
    moved = env.scene.palm_pose()
    assert np.all(np.linalg.norm(moved[:, :3] - start[:, :3], axis=1) > 1e-3)  # both palms pushed away
    env.flags_t[1] = 4  # as the guard flags a world that left the workspace
    step(push)
    after = env.scene.palm_pose()
    assert env.flags_t.tolist() == [0, 0]
    np.testing.assert_allclose(after[1], start[1], atol=1e-5)  # world 1 back at its start
    assert np.linalg.norm(after[0, :3] - start[0, :3]) > np.linalg.norm(moved[0, :3] - start[0, :3])  # world 0 on


def test_bench_env_scripted_case_replays_a_contact_rich_episode(bench_env):
    # --scripted: a recorded closed-loop episode of the scripted grasp, replayed through the env and the physics
    # alone; short episodes on the CPU (the grasp closes from step 50, so 60 steps reach the object)
    import trimesh

    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset, SceneConfig, resting_pose

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(256, seed=0).astype(np.float32)
    env = GraspEnv([EnvObject(box, cloud, resting_pose(box)[None])], [0, 0],
                   EnvConfig(episode_length=60, device="cpu", seed=0))
    r = bench_env._recorded_case(env, bench_env.scripted_actions(0), 2, 0.0, None, {})
    assert r["worlds"] == 2 and r["steps"] == 60 and "scripted" in r["actions"]
    assert r["env_steps_per_s"] > 0 and r["physics_only_steps_per_s"] > 0 and r["nan_worlds"] == 0
    assert r["contacts_per_world_mean"] > 2  # the box on the table and the closing fingers on the box
    loop = r["solver_loop"]  # the solver's iterations of each recorded step: per world, and the most over worlds
    cap = SceneConfig().iterations  # the scene's default cap (6 since session 34)
    assert loop["steps"] == 60 and loop["cap"] == cap
    assert 1 <= loop["world_mean"] <= loop["loop_mean"] <= loop["loop_max"] <= cap
    for flags in (["--scripted"], ["--object", "bowl_000"], ["--scripted", "--policy", "t"]):
        with pytest.raises(SystemExit):  # one object only; one action source only
            bench_env.main(["--library", "x", *flags, "--cases", "16x1,16x2", "--out", "y.json"])


def test_preset_set_writes_one_validated_variant_and_nothing_on_a_bad_key(tmp_path, capsys):
    # the GPU lease's PRESET_SET: a key set on a copy of the preset, the whole file validated before it is written
    import yaml

    from ugt.config import load_section
    from ugt.teachers.config import TeachConfig

    preset_set = tool("preset_set")
    out = tmp_path / "lc.yaml"
    assert preset_set.main([str(ROOT / "configs" / "demo_lease.yaml"), "teach.env.reward.lift_cap=0.1",
                            "rollout.keep=held", "--out", str(out)]) == 0
    cfg = load_section(out, "teach", TeachConfig)
    assert cfg.env.reward.lift_cap == 0.1 and cfg.worlds == 1024  # the set key, and the rest as the preset has it
    assert yaml.safe_load(out.read_text())["rollout"]["keep"] == "held"
    # smoke's teach.env is a YAML alias of its env section: the set reaches teach.env alone
    assert preset_set.main(["smoke", "teach.env.reward.lift_cap=0.05", "--out", str(tmp_path / "s.yaml")]) == 0
    d = yaml.safe_load((tmp_path / "s.yaml").read_text())
    assert d["teach"]["env"]["reward"]["lift_cap"] == 0.05 and "lift_cap" not in d["env"]["reward"]
    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    for args in (["teach.env.reward.lift_kap=0.1"], ["teach.worlds=-3"], ["teach.worlds"], ["teach.worlds.x=1"]):
        assert preset_set.main(["smoke", *args, "--out", str(bad)]) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.startswith("preset_set: error:") and "\n" not in err, err
        assert not bad.exists() and not list(tmp_path.glob(".bad*"))


def test_trim_hold_probe_refuses_a_missing_teacher_or_library_in_one_line(tmp_path):
    # tools/trim_hold_probe.sh checks its inputs before it writes anything (its run is CPU-minutes; docs/gpu.md)
    import os
    import subprocess

    work = tmp_path / "work"

    def probe(teachers, **env):
        return subprocess.run(["bash", str(ROOT / "tools" / "trim_hold_probe.sh"), str(teachers), "bowl_000", str(work)],
                              cwd=ROOT, capture_output=True, text=True, timeout=60, env={**os.environ, **env})

    r = probe(tmp_path / "no_teachers")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no teacher" in r.stderr and "bowl_000" in r.stderr
    (tmp_path / "t" / "bowl_000").mkdir(parents=True)
    (tmp_path / "t" / "bowl_000" / "config.json").write_text("{}")
    r = probe(tmp_path / "t", LIB64=str(tmp_path / "no_lib"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no library" in r.stderr and "device_prep" in r.stderr
    assert not work.exists()


def test_variant_students_are_compared_with_the_preset_student_and_held_is_kept(tmp_path):
    # device_session's variant steps (trim60, noise, keepheld, long): eval_<name>/ beside eval/, the same objects and eval poses
    import json

    session_results = tool("session_results")
    run = tmp_path / "run"

    def write_eval(folder, rates, held):
        objects = {o: {"split": "train", "category": o, "success": r, "held": h, "episodes": 10,
                       "mean_steps_at_goal": 20.0 * h, "left_goal": 1, "left_goal_last_step_median": 9.0}
                   for (o, r), h in zip(rates.items(), held)}
        (run / folder).mkdir(parents=True)
        (run / folder / "eval.json").write_text(json.dumps({
            "splits": {"train": {"success": sum(rates.values()) / len(rates), "held": sum(held) / len(held), "objects": 2,
                                 "mean_steps_at_goal": round(sum(20.0 * h for h in held) / len(held), 2)}},
            "objects": objects, "sizes": {}, "timing": {}, "device": "cpu", "policy": {"parameters": 1, "step": 2}}))

    write_eval("eval", {"a": 0.9, "b": 0.5}, [0.4, 0.2])
    write_eval("eval_trim60", {"a": 0.7, "b": 0.5}, [0.0, 0.1])
    out = session_results.eval_demo(run, "card", "2026-12-22")
    assert set(out["students"]) == {"K=12", "K=12 trim 60"} and "k12_vs_k0" not in out
    t = out["trim_vs_trim60"]
    assert t["success"]["train"] == {"objects": 2, "mean_difference": 0.1, "trim_better": 1, "trim60_better": 0, "ties": 1}
    assert t["held"]["train"] == {"trim": pytest.approx(0.3), "trim60": pytest.approx(0.05)}
    assert out["students"]["K=12"]["objects"]["a"]["held"] == 0.4
    a = out["students"]["K=12"]["objects"]["a"]  # how long it stayed at the goal, kept beside held
    assert (a["mean_steps_at_goal"], a["left_goal"], a["left_goal_last_step_median"]) == (8.0, 1, 9.0)
    assert t["mean_steps_at_goal"]["train"] == {"trim": 6.0, "trim60": 1.0}  # 20 x held, over the two objects
    assert "noise_vs_none" not in out
    # the action-noise variant (device_session's noise step) is compared the same way
    write_eval("eval_noise", {"a": 0.9, "b": 0.8}, [0.5, 0.5])
    out = session_results.eval_demo(run, "card", "2026-12-22")
    n = out["noise_vs_none"]
    assert n["success"]["train"]["noise_better"] == 1 and n["held"]["train"] == {"none": pytest.approx(0.3), "noise": 0.5}
    assert n["mean_steps_at_goal"]["train"] == {"none": 6.0, "noise": 10.0}
    write_eval("eval_long", {"a": 0.9, "b": 0.6}, [0.9, 0.5])  # device_session's long step: the same store, more steps
    out = session_results.eval_demo(run, "card", "2026-12-22")
    assert out["long_vs_default"]["held"]["train"] == {"default": pytest.approx(0.3), "long": pytest.approx(0.7)}
    assert out["long_vs_default"]["success"]["train"]["long_better"] == 1
    write_eval("eval_keepheld", {"a": 0.8, "b": 0.5}, [0.6, 0.4])  # the keepheld step: rollout.keep=held
    out = session_results.eval_demo(run, "card", "2026-12-22")
    k = out["keepheld_vs_success"]
    assert "K=12 keep held" in out["students"] and k["success"]["train"]["success_better"] == 1
    assert k["held"]["train"] == {"success": pytest.approx(0.3), "keep_held": pytest.approx(0.5)}
    # the daggerround step: its student beside K = 12, and its DAgger store in brief (who acted, beta)
    write_eval("eval_dagger1", {"a": 0.9, "b": 0.7}, [0.8, 0.6])
    (run / "trajectories_dagger1").mkdir()
    (run / "trajectories_dagger1" / "manifest.json").write_text(json.dumps({"trajectories": 20, "steps": 4000, "config": {
        "kind": "dagger_rollout", "acting": {"policy": "student:/w/run/student", "sha256": "ab"}, "teacher_mix": 0.3}}))
    out = session_results.eval_demo(run, "card", "2026-12-22")
    assert out["daggerround_vs_k12"]["held"]["train"] == {"k12": pytest.approx(0.3), "dagger_round": pytest.approx(0.7)}
    assert out["students"]["K=12 DAgger round"]["dagger_store"] == {
        "trajectories": 20, "steps": 4000, "acting": "student:/w/run/student", "teacher_mix": 0.3, "action_noise": 0.0}
    # the evalset step: the same checkpoint evaluated again under other keys (EVAL_SET), beside its own eval
    write_eval("eval_set", {"a": 0.9, "b": 0.6}, [0.6, 0.2])
    out = session_results.eval_demo(run, "card", "2026-12-22")
    e = out["evalset_vs_k12"]
    assert e["held"]["train"] == {"preset": pytest.approx(0.3), "eval_set": pytest.approx(0.4)}
    assert e["success"]["train"]["eval_set_better"] == 1 and "EVAL_SET" in e["what"]
    assert out["students"]["K=12 eval set"]["train"] == out["students"]["K=12"]["train"]  # one checkpoint


def _teachers_folder(root: Path, success: dict, without_done=()):
    """A `ugt teach` output folder: per object config.json, done.json (unless listed) and two checkpoints holding
    actor, critic and optimizer state; eval.json with the given success rates."""
    import json

    import torch

    for oid, rate in success.items():
        d = root / oid
        d.mkdir(parents=True)
        (d / "config.json").write_text(json.dumps({"object": oid}))
        if oid not in without_done:
            (d / "done.json").write_text(json.dumps({"iterations": 10}))
        for it in (5, 10):  # the latest (10) is what travels; 5 sorts after 10 as text
            torch.save({"actor_state_dict": {"w": torch.full((4,), float(it))}, "critic_state_dict": {"v": torch.zeros(64)},
                        "optimizer_state_dict": {"s": torch.zeros(256)}, "iter": it}, d / f"model_{it}.pt")
    (root / "eval.json").write_text(json.dumps({"objects": {k: {"success_rate": v} for k, v in success.items()}}))


def test_pack_actors_brings_the_teachers_home_across_calls_best_first(tmp_path, monkeypatch, capsys):
    import tarfile

    import torch

    pack = tool("pack_actors")
    teachers = tmp_path / "teachers"
    _teachers_folder(teachers, {"a_000": 0.5, "b_000": 1.0, "c_000": 0.0, "d_000": 0.9, "e_000": 0.7},
                     without_done=("e_000",))  # unfinished: never packed
    sent = tmp_path / "w" / "actors_sent.txt"
    sent.parent.mkdir()

    def call(out, *extra):
        monkeypatch.setattr(sys, "argv", ["pack_actors.py", "--teachers", str(teachers), "--out", str(out),
                                          "--sent", str(sent), *extra])
        pack.main()
        return sorted(p.name for p in out.iterdir())

    out1 = tmp_path / "out1"
    out1.mkdir()
    for k in range(6):  # session.tar.gz and the rest already take 6 of the 8 files
        (out1 / f"other{k}").write_bytes(b"x")
    assert call(out1, "--which", "all") == [f"other{k}" for k in range(6)] + ["teacher_b_000.tar", "teacher_d_000.tar"]
    assert "2 left for the next call" in capsys.readouterr().out
    assert call(tmp_path / "out2", "--which", "all") == ["teacher_a_000.tar", "teacher_c_000.tar"]
    assert sent.read_text().split() == ["b_000", "d_000", "a_000", "c_000"]
    assert call(tmp_path / "out3", "--which", "all") == []  # all home: nothing more

    with tarfile.open(tmp_path / "out2" / "teacher_a_000.tar") as tar:
        assert sorted(tar.getnames()) == ["a_000/config.json", "a_000/done.json", "a_000/model_10.pt"]
        tar.extractall(tmp_path / "home", filter="data")
    state = torch.load(tmp_path / "home" / "a_000" / "model_10.pt", weights_only=False)
    assert set(state) == {"actor_state_dict", "iter", "object_id"} and state["iter"] == 10
    assert torch.equal(state["actor_state_dict"]["w"], torch.full((4,), 10.0))

    # the default: only the best and the worst finished teacher, once; a tar over the byte budget stays behind
    sent.unlink()
    assert call(tmp_path / "out4") == ["teacher_b_000.tar", "teacher_c_000.tar"]
    sent.unlink()
    assert call(tmp_path / "out5", "--max-mib", "0.001") == []
    assert not sent.exists() or sent.read_text() == ""


def test_stage_teachers_splits_finished_teachers_into_carry_parts(tmp_path):
    import subprocess
    import tarfile

    teachers = tmp_path / "teachers"
    _teachers_folder(teachers, {"a_000": 0.5, "b_000": 1.0, "c_000": 0.0, "e_000": 0.7}, without_done=("e_000",))
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "devteach"

    def stage(part_kib, folder=teachers):
        return subprocess.run([sys.executable, str(root / "tools" / "stage_teachers.py"), str(folder), "--dest", str(out),
                               "--part-kib", str(part_kib)], capture_output=True, text=True)

    r = stage(10_000)
    assert r.returncode == 0 and "3 teachers in 1 part(s)" in r.stdout and "e_000" in r.stderr  # unfinished: skipped
    assert sorted(p.name for p in (out / "c0").iterdir()) == ["teacher_a_000.tar", "teacher_b_000.tar", "teacher_c_000.tar"]
    with tarfile.open(out / "c0" / "teacher_a_000.tar") as tar:  # the latest checkpoint only
        assert sorted(tar.getnames()) == ["a_000/config.json", "a_000/done.json", "a_000/model_10.pt"]
    size = (out / "c0" / "teacher_a_000.tar").stat().st_size
    r = stage(size * 2 // 1024)  # room for two a part
    assert r.returncode == 0 and "3 teachers in 2 part(s)" in r.stdout
    assert sorted(len(list(c.iterdir())) for c in out.iterdir()) == [1, 2]
    r = stage(size // 2 // 1024)  # a teacher bigger than a part: an error naming it; the staged parts stay
    last = r.stderr.strip().splitlines()[-1]  # (the line before it: e_000 skipped, unfinished)
    assert r.returncode == 2 and last.startswith("stage_teachers: teacher_") and "more than one call's part" in last
    assert sorted(len(list(c.iterdir())) for c in out.iterdir()) == [1, 2]
    r = stage(10_000, tmp_path / "none")
    assert r.returncode == 2 and "is not a folder" in r.stderr


def test_stage_teachers_part_size_is_what_a_call_leaves_beside_the_tracked_tree(tmp_path):
    """A device call carries 64 MiB with the tracked tree: the default part is 64 MiB less the tree less 1 MiB
    (session 37: 48.9 MiB parts were refused beside an 18.6 MiB tree)."""
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    (repo / "big.bin").write_bytes(b"\0" * (10 * 2**20))
    (repo / "untracked.bin").write_bytes(b"\0" * (5 * 2**20))  # not in git: not counted
    subprocess.run(["git", "-C", str(repo), "add", "big.bin"], check=True)
    assert tool("stage_teachers").part_kib_allowed(repo) == 64 * 1024 - 10 * 1024 - 1024


def test_student_rate_reads_the_log_windows_after_the_first(tmp_path):
    """session_results' student speed: the median samples/s of log.csv's windows after the first (compile and
    warm-up), the first window's seconds, and the median share of a window spent waiting for data."""
    rows = ["step,loss,l2,lr,grad_norm,samples_per_s,elapsed_s,data_s",
            "50,1,1,1e-4,1,1000.0,40.00,1.0",    # torch.compile's window
            "100,1,1,1e-4,1,9000.0,42.00,0.5",   # 2 s, a quarter waiting
            "150,1,1,1e-4,1,8000.0,44.50,1.25",  # 2.5 s, half
            "200,1,1,1e-4,1,10000.0,46.50,0.2"]  # 2 s, a tenth
    (tmp_path / "log.csv").write_text("\n".join(rows) + "\n")
    r = tool("session_results")._student_rate(tmp_path)
    assert r == {"samples_per_s_median": 9000.0, "first_window_step": 50, "first_window_s": 40.0,
                 "data_wait_share_median": 0.25}
    (tmp_path / "log.csv").write_text("\n".join(rows[:2]) + "\n")  # one window: no rate after warm-up
    assert tool("session_results")._student_rate(tmp_path) == {}


def test_bench_distill_times_both_data_paths_on_one_store(tmp_path):
    """tools/bench_distill.py on a tiny store: the resident and the streamed run each record their rate, their
    data-wait share and which path they took, and the ratio between them."""
    import json

    out = tmp_path / "bench_distill.json"
    # windows of 4 steps at batch 32: long enough for log.csv's millisecond clock to tell them apart
    tool("bench_distill").main(["--objects", "2", "--trajectories", "4", "--steps", "40", "--points", "64",
                                "--preset", str(ROOT / "configs/presets/smoke.yaml"), "--batch", "32",
                                "--train-steps", "12", "--log-every", "4", "--no-compile", "--device", "cpu",
                                "--out", str(out)])
    r = json.loads(out.read_text())
    assert r["config"]["store_steps"] == 320 and r["card"].startswith("CPU: ")
    assert r["versions"] == stack_versions() and r["versions"]["newton"]  # what the figures ran on
    assert set(r["cases"]) == {"resident", "streamed"}  # uncompiled: the CUDA-graph case is left out
    res, st = r["cases"]["resident"], r["cases"]["streamed"]
    assert res["resident"] is True and st["resident"] is False
    for c in (res, st):
        assert c["windows"] == 3 and c["samples_per_s_median"] > 0 and 0 <= c["data_wait_share_median"] <= 1
        assert c["steps"] == 12 and c["compile_mode"] is None
    assert r["resident_over_streamed"] == round(res["samples_per_s_median"] / st["samples_per_s_median"], 3)


def test_bench_distill_trains_its_own_steps_where_the_preset_sets_epochs_and_names_bad_modes(tmp_path, capsys):
    # session 29's lease: demo_lease's `epochs: 50` won over --train-steps 400, and each case ran 6,015 steps
    import json

    import yaml

    preset = yaml.safe_load((ROOT / "configs/presets/smoke.yaml").read_text())
    preset["student"] = {k: v for k, v in preset["student"].items() if k != "steps"} | {"epochs": 50}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(preset))
    out = tmp_path / "b.json"
    args = ["--objects", "2", "--trajectories", "2", "--steps", "40", "--points", "64", "--preset",
            str(tmp_path / "p.yaml"), "--batch", "32", "--train-steps", "4", "--log-every", "2", "--no-compile",
            "--device", "cpu", "--out", str(out)]
    tool("bench_distill").main(args + ["--modes", "resident"])
    r = json.loads(out.read_text())
    assert r["cases"]["resident"]["steps"] == 4 and r["config"]["student"]["epochs"] is None
    with pytest.raises(SystemExit):
        tool("bench_distill").main(args + ["--modes", "resident:fastest"])
    assert "--modes: resident:fastest is not DATA[:COMPILE_MODE]" in capsys.readouterr().err


def test_bench_student_times_each_batch_and_compile_mode_and_refuses_bad_ones(tmp_path, capsys):
    """bench_student at tiny widths on the CPU, eager: one row per (batch, case), each naming its batch; a bad
    --batch or --compile-modes is argparse's one-line error before anything runs."""
    import json

    bench_student = tool("bench_student")
    out = tmp_path / "b.json"
    assert bench_student.main(["--device", "cpu", "--batch", "8,16", "--cases", "ours-broadcast,ours-k0", "--iters", "1",
                               "--blocks", "1", "--d-model", "16", "--heads", "2", "--ffn", "32", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["versions"] == stack_versions() and result["versions"]["torch"]
    rows = result["results"]
    assert [(r["batch"], r["case"], r["compiled"], r["compile_mode"]) for r in rows] == [
        (8, "ours-broadcast", False, None), (8, "ours-k0", False, None),
        (16, "ours-broadcast", False, None), (16, "ours-k0", False, None)]
    assert all(r["samples_per_s"] > 0 for r in rows)
    for bad, says in ((["--batch", "8,x"], "give sizes as integers"), (["--batch", "0"], "of 1 or more"),
                      (["--compile", "--compile-modes", "fast"], "unknown compile mode 'fast'")):
        with pytest.raises(SystemExit):
            bench_student.main(["--device", "cpu", *bad])
        assert says in capsys.readouterr().err


def test_a_lease_on_earlier_teachers_writes_their_reeval_and_keeps_teachers_json(tmp_path):
    # TEACHERS_FROM: the lease evaluates teachers another lease trained; their training record must not be
    # relabelled with this lease's card
    import json

    root = tmp_path / "session"
    teachers = root / "results" / "run" / "teachers"
    (teachers / "box_000").mkdir(parents=True)
    (root / "logs").mkdir()
    (root / "results" / "card.txt").write_text("NVIDIA H100 80GB HBM3\n")
    (root / "results" / "teachers_from.txt").write_text("/tmp/teachers_in\n")
    (teachers / "box_000" / "done.json").write_text(json.dumps({"iterations": 10, "train_seconds": 20.0}))
    (teachers / "eval.json").write_text(json.dumps({"objects": {
        "box_000": {"success_rate": 0.5, "held_rate": 0.1, "episodes": 100, "checkpoint": "model_9.pt"},
        "mug_000": {"success_rate": 1.0, "held_rate": 0.4, "episodes": 100},
        "cup_000": {"success_rate": 1.0, "held_rate": 0.4, "episodes": 100, "iterations": 30}}}))
    tgz = session_tarball(root, tmp_path / "session.tar.gz")
    out = tmp_path / "docs"
    out.mkdir()
    earlier = {"card": "NVIDIA H200", "date": "2026-12-24", "mean_success_rate": 0.7,
               "objects": [{"object": "box_000", "success_rate": 0.4, "eval_held_rate": 0.0},
                           {"object": "mug_000", "success_rate": 1.0, "eval_held_rate": 0.5},
                           {"object": "cup_000", "success_rate": 0.2, "iterations": 10}]}  # another cup teacher
    (out / "teachers.json").write_text(json.dumps(earlier))
    tool("session_results").main([str(tgz), "--out", str(out)])
    assert json.loads((out / "teachers.json").read_text()) == earlier  # untouched
    r = json.loads((out / "teachers_reeval.json").read_text())
    assert r["card"] == "NVIDIA H100 80GB HBM3" and r["teachers_from"] == "/tmp/teachers_in"
    assert r["earlier"] == {"card": "NVIDIA H200", "date": "2026-12-24", "mean_success_rate": 0.7}
    assert r["mean_success_rate"] == round(2.5 / 3, 4) and r["teachers_at_or_above_0.8"] == 2
    box, cup = r["objects"][0], r["objects"][1]
    assert box["object"] == "box_000" and box["earlier_success_rate"] == 0.4 and box["earlier_held_rate"] == 0.0
    assert cup["object"] == "cup_000" and cup["earlier_success_rate"] is None  # trained for other iterations
    assert r["success_diff_vs_earlier"] == {"objects": 2, "mean": 0.05, "max_abs": 0.1, "same": 1}


def test_the_pipeline_log_tells_a_lease_that_trained_no_teacher(tmp_path):
    session_results = tool("session_results")
    (tmp_path / "logs").mkdir()
    (tmp_path / "res").mkdir()
    log = tmp_path / "logs" / "pipeline.log"
    log.write_text("=== teach: ugt teach ...\nteach: 16 objects on this rank (16 done, 0 to train), 10 iterations\n")
    assert session_results.teachers_trained_earlier(tmp_path / "res", tmp_path / "logs")
    log.write_text("teach: 16 objects on this rank (3 done, 13 to train), 10 iterations\n")
    assert session_results.teachers_trained_earlier(tmp_path / "res", tmp_path / "logs") is None


def test_expected_most_over_worlds_matches_sampling_worlds_from_the_pooled_counts():
    # tools/solver_iterations.py --extrapolate: E[max of W draws] from the empirical CDF, against drawing W counts
    # with replacement many times
    expected_max = tool("solver_iterations").expected_max
    rng = np.random.default_rng(0)
    counts = np.minimum(rng.geometric(0.45, size=(200, 64)), 15)  # [steps, worlds], a long-tailed count
    for w in (1, 8, 64, 1000):
        draws = rng.choice(counts.ravel(), size=(20000, w)).max(axis=1)
        assert expected_max(counts, w) == pytest.approx(draws.mean(), abs=0.06), w  # about 5 standard errors
    assert expected_max(counts, 1) == pytest.approx(counts.mean())  # one world: the mean
    assert expected_max(counts, 10**9) == pytest.approx(counts.max())  # never beyond the largest count seen
    assert expected_max(np.full((3, 4), 2), 100) == 2.0


def test_env_loop_split_times_the_physics_and_the_rest_of_the_env_step_apart(bench_env):
    # the env's own loop split at Scene.step: delays put into the physics and into the env's post-physics pass
    # (it runs twice a step: after the physics and after the reset) must come out in their own parts
    import time

    import torch
    import trimesh

    from ugt.sim.env import EnvConfig, EnvObject, GraspEnv
    from ugt.sim.scene import ObjectAsset, resting_pose

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(256, seed=0).astype(np.float32)
    env = GraspEnv([EnvObject(box, cloud, resting_pose(box)[None])], [0, 0], EnvConfig(episode_length=60, device="cpu"))
    env.reset()
    scene_step, post = env.scene.step, env._post_physics

    def slow_physics(a=None):
        time.sleep(0.03)
        scene_step(a)

    def slow_post(mask=None):
        time.sleep(0.01)
        post(mask)

    env.scene.step, env._post_physics = slow_physics, slow_post
    split = bench_env.env_loop_split(env, lambda i: torch.zeros(2, 24), 4)
    assert split["steps"] == 4 and split["device_timing"] == "host clock"
    assert split["physics_ms_per_step"] >= 30 and split["env_ms_per_step"] >= 20
    assert split["env_ms_per_step"] < split["physics_ms_per_step"]  # the physics' 30 ms sleep is not in env's part
    assert 0 <= split["between_ms_per_step"] < 10
    assert split["env_over_physics"] == round(split["env_ms_per_step"] / split["physics_ms_per_step"], 4)
    assert "step" not in vars(env.scene) and env.scene.step == env.scene.step  # the timing wrapper is removed
    assert int(env.progress_t[0]) == 4  # the four steps were real env steps


def test_bench_env_summary_prints_both_shapes_of_the_loop_split(bench_env, tmp_path, capsys, monkeypatch):
    # a capture_step case records the step whole (no physics part): the summary must print it, not fail on it
    split = {"steps": 2, "physics_ms_per_step": 2.0, "env_ms_per_step": 0.5, "between_ms_per_step": 0.1,
             "env_over_physics": 0.25, "device_timing": "host clock"}
    whole = {"steps": 2, "step_ms_per_step": 2.4, "device_timing": "cuda events", "note": "one graph"}
    base = {"worlds": 4, "objects": 1, "env_steps_per_s": 10, "physics_only_steps_per_s": 11, "kernel_overhead": 0.1,
            "gpu_mem_mb": None, "nan_worlds": 0}
    cases = iter([{**base, "scene_overrides": {}, "env_loop_split": split},
                  {**base, "scene_overrides": {"capture_step": True}, "env_loop_split": whole}])
    monkeypatch.setattr(bench_env, "run_case", lambda *a, **k: next(cases))
    lib = tmp_path / "lib"
    lib.mkdir()
    assert bench_env.main(["--library", str(lib), "--device", "cpu", "--cases", "4x1,4x1/capture_step=true",
                           "--out", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "physics 2.0, env 0.5 (+25.0% of its physics)" in out and "2.4 (one graph, not split)" in out


def test_bench_env_mjx_peer_failure_keeps_the_cases_and_a_peer_sits_beside_the_same_scene(bench_env, tmp_path,
                                                                                          monkeypatch):
    """--mjx: a peer that cannot run (no JAX, an mujoco-mjx that does not match) is recorded as an error after the
    cases, which stay; one that runs is set beside our case at its world count without scene overrides."""
    import json
    import types

    base = {"objects": 1, "env_steps_per_s": 10, "physics_only_steps_per_s": 11, "kernel_overhead": 0.1,
            "gpu_mem_mb": None, "nan_worlds": 0}
    rates = {(): 100, ("iterations",): 120}
    monkeypatch.setattr(bench_env, "run_case", lambda lib, w, k, *a, **kw: {
        **base, "worlds": w, "env_steps_per_s": rates[tuple(a[5] or {})], "scene_overrides": a[5] or {}})
    lib = tmp_path / "lib"
    lib.mkdir()
    fake = types.ModuleType("peer_mjx")

    def broken(*a, **k):
        raise ModuleNotFoundError("No module named 'jax'")

    fake.time_mjx = broken
    monkeypatch.setitem(sys.modules, "peer_mjx", fake)
    out = tmp_path / "b.json"
    args = ["--library", str(lib), "--device", "cpu", "--cases", "4x1/iterations=5,4x1", "--mjx", "4", "--out", str(out)]
    assert bench_env.main(args) == 0
    r = json.loads(out.read_text())
    assert [c["env_steps_per_s"] for c in r["cases"]] == [120, 100]
    assert r["peer_mjx"]["error"] == "ModuleNotFoundError: No module named 'jax'" and "peer_mjx_steps_per_s" not in r
    fake.time_mjx = lambda worlds, **k: {"worlds": worlds, "error": "no GPU", "steps_per_s": None}  # its own record
    assert bench_env.main(args) == 0
    r = json.loads(out.read_text())
    assert r["peer_mjx"]["error"] == "no GPU" and "peer_mjx_steps_per_s" not in r
    fake.time_mjx = lambda worlds, **k: {"worlds": worlds, "steps_per_s": 7}
    assert bench_env.main(args) == 0
    r = json.loads(out.read_text())
    assert r["peer_mjx_steps_per_s"] == 7 and r["peer_mjx"]["ours_env_steps_per_s_same_worlds"] == 100  # not 120


def test_bench_env_case_times_its_loop_both_ways_and_splits_it_before_the_physics_alone_loop(bench_env, monkeypatch):
    # a real run_case on the CPU (2 worlds, one box): the timed loop's record by the host clock and inside env.step,
    # and the env's own loop split measured right after the timed loop, before the physics-alone loop moves the
    # worlds into other states (run 9's split came after it and read 1 ms a step below the timed loop)
    import trimesh

    from ugt.sim.env import EnvObject
    from ugt.sim.scene import ObjectAsset, resting_pose

    box = ObjectAsset.box(0.06, id="box")
    cloud = trimesh.Trimesh(*box.pieces[0]).sample(256, seed=0).astype(np.float32)
    monkeypatch.setattr(bench_env, "_pick_objects",
                        lambda *a, **k: [EnvObject(box, cloud, resting_pose(box)[None])])
    order = []
    split, phys = bench_env.env_loop_split, bench_env.physics_step
    monkeypatch.setattr(bench_env, "env_loop_split", lambda *a: order.append("split") or split(*a))
    monkeypatch.setattr(bench_env, "physics_step", lambda env: order.append("physics_alone") or phys(env))
    c = bench_env.run_case(Path("unused"), 2, 1, steps=3, phys_steps=2, device="cpu", seed=0)
    assert order == ["split", "physics_alone"]
    t = c["timed_loop_ms_per_step"]
    assert t["in_step_timing"] == "host clock" and 0 < t["in_step"] <= t["host_clock"]
    assert c["env_steps_per_s"] == pytest.approx(2e3 / t["host_clock"], abs=1)  # the rate is the host clock's
    assert c["env_loop_split"]["steps"] == 200 and c["env_loop_split"]["device_timing"] == "host clock"
    assert c["nan_worlds"] == 0 and c["obs_finite_at_end"]


def test_device_wheels_prunes_the_wheelhouse_to_pyprojects_pins(tmp_path):
    """tools/device_wheels.py: stage.sh's wheelhouse holds shared/device/wheels.txt's Newton 1.8 / MuJoCo 3.17 beside our
    pins; the wheels pinned at another version go, and a missing pin or a leftover second version is an error that
    removes nothing."""
    dw = tool("device_wheels")
    (tmp_path / "pyproject.toml").write_text(
        '[project]\nname = "x"\ndependencies = ["numpy>=1.26", "newton==1.9.0", "mujoco==4.1.0", "mujoco-core==4.1.0",\n'
        '  "Mujoco_Warp==4.1.0", "rsl-rl-lib==5.5.1"]\n')
    pinned = dw.pins(tmp_path / "pyproject.toml")
    assert pinned == {"newton": "1.9.0", "mujoco": "4.1.0", "mujoco-core": "4.1.0", "mujoco-warp": "4.1.0",
                      "rsl-rl-lib": "5.5.1"}  # numpy>=1.26 is not a pin; names compare normalized
    house = tmp_path / "wheels"
    house.mkdir()
    names = ["newton-1.8.0-py3-none-any.whl", "newton-1.9.0-py3-none-any.whl",
             "mujoco-3.17.0-cp312-cp312-manylinux_2_28_x86_64.whl", "mujoco-4.1.0-py3-none-any.whl",
             "mujoco_core-4.1.0-cp312-cp312-manylinux_2_28_x86_64.whl", "mujoco_warp-3.17.0-py3-none-any.whl",
             "mujoco_warp-4.1.0-py3-none-any.whl", "rsl_rl_lib-5.5.1-py3-none-any.whl", "trimesh-5.2.5-py3-none-any.whl"]
    for n in names:
        (house / n).write_bytes(b"")
    (house / "mujoco_warp-4.1.0-py3-none-any.whl").unlink()  # a pin without its wheel: an error, nothing removed
    with pytest.raises(ValueError, match="mujoco-warp==4.1.0"):
        dw.prune(house, pinned)
    assert len(list(house.iterdir())) == len(names) - 1
    (house / "mujoco_warp-4.1.0-py3-none-any.whl").write_bytes(b"")
    (house / "trimesh-4.0.0-py3-none-any.whl").write_bytes(b"")  # unpinned, two versions: pip would refuse both
    with pytest.raises(ValueError, match="two versions.*trimesh"):
        dw.prune(house, pinned)
    (house / "trimesh-4.0.0-py3-none-any.whl").unlink()
    assert sorted(dw.prune(house, pinned)) == ["mujoco-3.17.0-cp312-cp312-manylinux_2_28_x86_64.whl",
                                               "mujoco_warp-3.17.0-py3-none-any.whl", "newton-1.8.0-py3-none-any.whl"]
    assert sorted(p.name for p in house.iterdir()) == sorted(set(names) - {
        "newton-1.8.0-py3-none-any.whl", "mujoco-3.17.0-cp312-cp312-manylinux_2_28_x86_64.whl",
        "mujoco_warp-3.17.0-py3-none-any.whl"})
    assert dw.main(["--pyproject", str(tmp_path / "pyproject.toml"), str(tmp_path / "none")]) == 2
    # the repository's own pins: the physics stack the device gets is the one CI tests
    assert {k: v for k, v in dw.pins(ROOT / "pyproject.toml").items() if k in ("newton", "mujoco-warp")} == {
        "newton": metadata.version("newton"), "mujoco-warp": metadata.version("mujoco-warp")}


def test_replot_draws_archived_plots_from_their_json_and_names_bad_input(tmp_path, monkeypatch):
    """Archived leases keep JSON only: report, diversity and teacher-curve plots redraw from it (session 38)."""
    import gzip
    import json
    import shutil

    arch = tmp_path / "docs" / "results" / "demo_h100_session1" / "eval"
    arch.mkdir(parents=True)
    for name in ("report.json", "diversity.json"):
        shutil.copy(ROOT / "docs" / "results" / "demo" / "eval" / name, arch / name)
    run = {"card": "c", "date": "d", "teachers": {"box": {"/success": {"iteration": [0, 10], "value": [0.1, 0.5]},
                                                          "Train/mean_reward": {"iteration": [0, 10], "value": [1, 2]}}}}
    curves = tmp_path / "docs" / "results" / "teacher_curves_h100_session1.json.gz"
    curves.write_bytes(gzip.compress(json.dumps(run).encode()))
    monkeypatch.chdir(tmp_path)
    tool("replot").main(["docs/results"])
    for png in (arch / "report.png", arch / "diversity.png", curves.with_name("teacher_curves_h100_session1.png")):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    tool("replot").main([str(arch / "report.json"), "--out", "redrawn"])
    assert (tmp_path / "redrawn" / "docs" / "results" / "demo_h100_session1" / "eval" / "report.png").is_file()
    (arch / "diversity.json").write_text("{not json")
    with pytest.raises(SystemExit, match="diversity.json is not readable JSON"):
        tool("replot").main([str(arch / "diversity.json")])
    with pytest.raises(SystemExit, match="does not exist"):
        tool("replot").main(["docs/results/nowhere"])


def test_a_leases_later_bench_env_cases_become_a_run_of_their_own_once(tmp_path):
    """ONLY=bench_env_more writes bench_env_more.json beside bench_env.json; session_results appends both as runs,
    and reading the same tarball again adds neither twice."""
    import json

    root = tmp_path / "session"
    (root / "logs").mkdir(parents=True)
    (root / "results").mkdir()
    (root / "results" / "card.txt").write_text("NVIDIA H100 80GB HBM3, 81559 MiB, 580.00\n")
    first = {"benchmark": "env", "card": "NVIDIA H100 80GB HBM3", "date": "2026-12-25T08:49:19+00:00",
             "cases": [{"worlds": 16384, "objects": 1, "env_steps_per_s": 1211145}]}
    later = {**first, "date": "2026-12-25T09:11:39+00:00",
             "cases": [{"worlds": 16384, "objects": 1, "scene_overrides": {"capture_step": True}}]}
    (root / "results" / "bench_env.json").write_text(json.dumps(first))
    (root / "results" / "bench_env_more.json").write_text(json.dumps(later))
    tgz = session_tarball(root, tmp_path / "session.tar.gz")
    out = tmp_path / "docs"
    out.mkdir()
    earlier = {**first, "date": "2026-12-24T00:00:00+00:00"}
    (out / "bench_env.json").write_text(json.dumps({"benchmark": "env", "runs": [earlier]}))
    session_results = tool("session_results")
    for _ in range(2):
        session_results.main([str(tgz), "--out", str(out)])
    runs = json.loads((out / "bench_env.json").read_text())["runs"]
    assert [r["date"] for r in runs] == [earlier["date"], first["date"], later["date"]]
    assert runs[2]["cases"][0]["scene_overrides"] == {"capture_step": True}
