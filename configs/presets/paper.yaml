# paper: the paper's sizes (12K settled poses per object: 10K teacher training, 1K rollout, 1K evaluation).
poses:
  train: 10000
  rollout: 1000
  eval: 1000
  worlds: 16384
encoder:  # S-Encoder and V-Encoder: batch 100, Adam lr 5e-4, 800K iterations; V loss 1.0 CD + 0.1 distill
  batch_size: 100
  lr: 5.0e-4
  iterations: 800000
  checkpoint_every: 10000
  log_every: 100
  distill_weight: 0.1
