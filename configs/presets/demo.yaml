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
teach:  # the paper's network and PPO, far fewer iterations; 4 teachers share one env
  worlds: 1000
  iterations: 500
  # One teacher of 1,024 worlds took 0.31 s an iteration on an H200 (docs/results/logs/
  # bench_teachers_h200_partial.log): 500 iterations x 4 groups is ~10-40 min depending on how well
  # K = 4 overlaps; the budget keeps the four groups within ~32 min whatever the card.
  max_minutes: 8
  checkpoint_every: 100
  together: 4
  eval_episodes: 100
  eval_worlds: 100
rollout:
  trajectories_per_object: 50
  worlds: 100
student:  # the authors' architecture; one GPU, a short run
  batch_size: 8192
  steps: 20000
  checkpoint_every: 2000
  log_every: 100
  compile: true
distill:
  num_workers: 4
eval:
  episodes_per_object: 100
  worlds: 16384
pipeline:  # 16 teachers (one per family) on one GPU; evaluation on 8 + 8 unseen objects
  library: default
  train_objects: 16
  test_seen_objects: 8
  test_unseen_objects: 8
  vision: true  # then the vision branch: vision rollout (256 px cameras), V-Encoder, vision student, eval
