# demo_lease: the demo preset cut to fit one 30-minute GPU lease (the workplace's device budget), which is
# how docs/results/{teachers,eval_demo}.json were made. The paper's task, network and PPO; far less of
# everything else: 16 teachers (one per family) trained together for 9 minutes of wall clock, M = 100
# trajectories each from 500 poses, a short student run, then the vision branch. Pose counts are cut too: settling 68K poses took
# a whole 10-minute call in the first lease (before the drop scene was replicated). Use `--preset demo`
# where you have a GPU for an hour.
#   ugt pipeline --preset configs/demo_lease.yaml --out runs/demo_lease
pipeline:
  library: default
  train_objects: 16
  test_seen_objects: 8
  test_unseen_objects: 8
  vision: true  # the vision branch after the state stages (the third call): vision rollout, V-Encoder, student, eval
  rollout_min_teacher_success: 0.0  # 11 of 16 teachers never succeeded in session 4: their rollouts filled nothing
poses:
  train: 512
  rollout: 500
  eval: 100
  worlds: 16384
encoder:
  batch_size: 100
  lr: 5.0e-4
  iterations: 4000
  checkpoint_every: 1000
  log_every: 100
teach:
  worlds: 1024  # per teacher: 16 x 1,024 = 16,384 worlds in one Newton model
  together: 16
  iterations: 10000  # the paper's; the time budget ends training first
  max_minutes: 9  # session 4 ran 11 (teachers.json); 9 from session 6, whose lease runs bench_env first and the vision branch last
  # Since session 16 a call's deadline sends TERM 30 s early and every teacher saves on it, so periodic checkpoints
  # only guard against a KILL. At 20, log + checkpoint took 37 s of each 424-s call in session 17 (16 teachers
  # x ~50 MB (actor, critic, Adam) every 20 iterations, beside the per-iteration logging; teachers.json calls[].loop_split_s);
  # at 50, 18.2 s of session 24's 603-s loop (2.6 s a save). Since session 19 the pipeline runs detached across a
  # lease's calls, so only a machine taken back mid-lease kills it, and that loses the run either way: 200.
  checkpoint_every: 200
  tf32: true  # TF32 matmuls in the teachers' networks (tools/bench_ppo_update.py times both)
  model:  # half the paper's 0.8: a lease gives each teacher ~300 updates, and on the CPU the 0.4 box teacher held the
    init_std: 0.4  # box sooner (return 59.5 against 17 at update 224; docs/results/logs/lift_gate_probe_cpu.log)
  eval_episodes: 100
  eval_worlds: 100
rollout:  # M = 100 from up to 500 poses: a teacher needs 20% success to fill its quota
  trajectories_per_object: 100
  worlds: 500
  # The whole episode up to its last step at the goal, not the paper's first success + 60 (configs/presets/paper.yaml):
  # students trained on the paper's cut never saw what follows step ~70 and held their object at the end in 0.3-1.1%
  # of episodes (session 22, docs/gpu.md); on the CPU, 60 -> 200 took a small student's held episodes from 0 to 9
  # of 96 over three runs on two bowl teachers, and its success from 50 / 66 / 100% to 81 / 78 / 100%
  # (docs/results/logs/trim_hold_probe_cpu.log). About 2.8x the stored steps.
  trim_after_success: 200
student:
  batch_size: 2048  # 8,192 left the 4 loader workers without a full batch (17,159 steps in session 4)
  # Passes over the store, not a step count (until session 28: 1,500 steps). Students fell short of their teachers
  # at 12.5 and 16 passes (sessions 25 and 28: 67% and 95% of their success, 13% and 12% of their hold); at 49
  # passes session 28's had 101% and 44%, and session 24's gained nothing from 92 over 30 (docs/gpu.md).
  # 50 passes over session 28's 187,792 stored steps are 4,585 steps: 135 s for 4,500 on its H200, plus about
  # 50 s where torch.compile's cache is cold (the first 50 steps took 58.6 s in its first student, 5.5 s in its second).
  epochs: 50
  checkpoint_every: 500
  log_every: 50
  compile: true
  # CUDA graphs: at batch 2,048 a K = 12 step is launch-bound; bench_student on an H100 (session 29,
  # docs/results/bench_student.json) trained 227,066 samples/s with them against 91,847 without (2.47x; 1.02x at
  # 8,192). In the whole training loop not yet measured on a GPU (bench_distill's resident:reduce-overhead);
  # a lease can fall back with PRESET_SET="student.compile_mode=default".
  compile_mode: reduce-overhead
distill:
  # No loader workers: see the same setting's comment in configs/presets/demo.yaml.
  num_workers: 0
eval:
  episodes_per_object: 100
  worlds: 16384
