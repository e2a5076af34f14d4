# smoke: every stage for real on 2 CPU cores in minutes; its numbers mean nothing.
poses:
  train: 16
  rollout: 4
  eval: 4
  worlds: 64
  settle_seconds: 1.0
  device: cpu
encoder:
  batch_size: 16
  iterations: 50
  checkpoint_every: 25
  log_every: 10
  eval_rotations: 2
  device: cpu
