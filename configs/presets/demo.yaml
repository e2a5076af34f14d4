# demo: one GPU, under an hour.
poses:
  train: 1000
  rollout: 100
  eval: 100
  worlds: 16384
