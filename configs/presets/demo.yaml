# demo: one GPU, under an hour.
poses:
  train: 1000
  rollout: 100
  eval: 100
  worlds: 16384
encoder:
  batch_size: 100
  lr: 5.0e-4
  iterations: 20000
  checkpoint_every: 2000
  log_every: 100
teach:  # the paper's network and PPO, far fewer iterations; all 16 teachers share one env
  worlds: 1024
  iterations: 10000  # the budget below ends training first
  # 16 together with the batched update and TF32 ran 316 iterations in 11 minutes on an H100 (session 4,
  # docs/results/teachers.json; 2 of 16 teachers at 78-81% success); 25 minutes give about 700.
  max_minutes: 25
  checkpoint_every: 50
  together: 16
  tf32: true
  eval_episodes: 100
  eval_worlds: 100
rollout:
  trajectories_per_object: 50
  worlds: 100
  trim_after_success: 200  # the whole episode, not the paper's first success + 60: see configs/demo_lease.yaml
student:  # the authors' architecture; one GPU, a short run
  batch_size: 8192
  steps: 20000
  checkpoint_every: 2000
  log_every: 100
  compile: true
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
