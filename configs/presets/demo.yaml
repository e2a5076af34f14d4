# demo: one GPU, under an hour. The demo_lease settings (configs/demo_lease.yaml: every stage of them measured on
# H100s and H200s, sessions 16-33, docs/gpu.md) with 27 minutes of teaching instead of 9-15, 10,000 encoder
# iterations instead of 4,000, and one DAgger round after each student. The teachers get most of the hour: the
# students' hold is bounded by their teachers' (docs/gpu.md, `against_teachers`), and session 25's 20-minute
# teachers held in 48.9% where session 28's 15-minute ones held in 25%. The students train 50 passes over the store
# (session 28: 44% of their teachers' hold at 49 passes, 12% at 16); the DAgger round then took session 33's
# student from 46% of its teachers' hold to 102%. Teaching was 30 minutes until the round came in.
#
# Estimated time from the stages' measured seconds (not run end to end: a lease is 30 minutes):
#   library build ~2 min (CPU; 201 s on 2 cores, bench_assets.json) + hand and poses 1.4 (81 s, session 24)
#   + teach 27.9 (27 + 54 s setup and saves, session 24) + teach eval, rollout 0.8 (10 + 37 s, session 24)
#   + S-Encoder 1.9 (10,000 x 100 at 8,625 samples/s, session 24's slowest)
#   + student 1.0 (50 passes over ~280,000 stored steps, 16 x 100 trajectories of session 25's mean 175 steps,
#     at 223,482 samples/s, session 33's slower H100 student with CUDA graphs) + eval 0.4 (24 s)
#   + DAgger round 2.7 (its rollout 68 s, session 33's 64 s for 15 objects; 25 passes over the ~600,000 steps of
#     both stores at the same rate, 67 s; its eval 24 s)
#   + vision rollout ~3.8 (142 s for 872 trajectories, session 16; ~1,400 here) + V-Encoder 1.4 (33 s for 4,000,
#     session 16) + vision student 1.0 (at the state one's rate: not yet measured on a GPU with CUDA graphs)
#   + vision eval ~2.5 (136 s for 25 objects) + the vision DAgger round ~7.4 (a vision rollout, 25 passes, a vision
#     eval, each at the seconds above; not yet run on a GPU) = about 54 minutes.
#   ugt pipeline --preset demo --out runs/demo
poses:
  train: 512
  rollout: 500
  eval: 100
  worlds: 16384
encoder:
  batch_size: 100
  lr: 5.0e-4
  iterations: 10000
  checkpoint_every: 2000
  log_every: 100
teach:  # the paper's network and PPO, far fewer iterations; all 16 teachers share one env
  worlds: 1024
  together: 16
  iterations: 10000  # the paper's; the time budget ends training first
  # 16 x 1,024 worlds ran 356 iterations in 10 minutes on an H100 (session 24) and 677 in 19 (session 22): 27
  # minutes give about 960, a tenth of the paper's
  max_minutes: 27
  checkpoint_every: 200  # the teachers also save when stopped (TERM); see configs/demo_lease.yaml
  tf32: true
  model:
    init_std: 0.4  # as demo_lease, which trained every GPU teacher since session 16 (the paper's 0.8 is the default)
  eval_episodes: 100
  eval_worlds: 100
rollout:  # M = 100 from up to 500 poses: a teacher needs 20% success to fill its quota
  trajectories_per_object: 100
  worlds: 500
  trim_after_success: 200  # the whole episode, not the paper's first success + 60: see configs/demo_lease.yaml
student:  # the authors' architecture; 50 passes over the store as demo_lease (why: its comment)
  batch_size: 2048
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
  # No loader workers. Measured when the loader still started its workers anew each epoch (a store this
  # small is one epoch every few dozen batches): at 25K steps and batch 2,048 on a 2-core CPU, 4 workers read
  # 41-51K samples/s and the main process alone 141-171K (docs/results/logs/reader_small_store_cpu.log);
  # session 16's H100 student trained at 32K samples/s with 4. The workers now persist across epochs
  # (distill.make_batches), which that log does not measure. The paper preset, whose epochs are long, keeps 8.
  num_workers: 0
eval:
  episodes_per_object: 100
  worlds: 16384
pipeline:  # 16 teachers (one per family) on one GPU; evaluation on 8 + 8 unseen objects
  library: default
  train_objects: 16
  test_seen_objects: 8
  test_unseen_objects: 8
  vision: true  # then the vision branch: vision rollout (256 px cameras), V-Encoder, vision student, eval
  rollout_min_teacher_success: 0.0  # teachers that never succeeded in `teach eval` are not rolled out
  # One DAgger round after each student (ours; the paper's method is 0). In three replicates at demo_lease sizes
  # (15 train objects; sessions 33, 35, 37) it took the K = 12 student's hold on train 2.1-2.8x higher (17.6 -> 39.1%,
  # 13.9 -> 29.0%, 11.1 -> 31.5% of episodes; a student trained 25 more passes alone gets two fifths to half of it),
  # for about 4 minutes; held-out success moved -9.7 to +5.9 points with no reliable sign (daggerround_vs_k12 in
  # docs/results/eval_demo.json and eval_demo_h100_session3{3,5}.json). Kept for the hold; 0 is the paper's method.
  dagger_rounds: 1
  dagger_round_epochs: 25
