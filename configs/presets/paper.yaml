# paper: the paper's sizes (12K settled poses per object: 10K teacher training, 1K rollout, 1K evaluation).
poses:
  train: 10000
  rollout: 1000
  eval: 1000
  worlds: 16384
