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
