# paper: the paper's sizes. Poses: 10K teacher training, 1K evaluation, and 1.5K rollout (not 1K): rollout
# keeps M = 1,000 successful trajectories, one per pose, so a teacher below 100% success needs more poses.
poses:
  train: 10000
  rollout: 1500
  eval: 1000
  worlds: 16384
encoder:  # S-Encoder and V-Encoder: batch 100, Adam lr 5e-4, 800K iterations; V loss 1.0 CD + 0.1 distill
  batch_size: 100
  lr: 5.0e-4
  iterations: 800000
  checkpoint_every: 10000
  log_every: 100
  distill_weight: 0.1
teach:  # MLP 1024-1024-512-512 ELU, std 0.8, 1000 envs, 16 steps/update, 10K iterations, PPO as in the paper
  worlds: 1000
  iterations: 10000
  num_steps_per_env: 16
  checkpoint_every: 500
  eval_episodes: 1000
  eval_worlds: 1000
rollout:  # M = 1000 successful trajectories per object, trimmed to first success + 60
  trajectories_per_object: 1000
  worlds: 1000
  trim_after_success: 60
student:  # the authors' model; batch 800 trajectories x 200 steps = 160K samples over 8 ranks
  batch_size: 20000  # per rank
  epochs: 100  # the paper's; distill sets the steps from the store (train.json reports both)
  checkpoint_every: 5000
  log_every: 100
  compile: true
distill:
  num_workers: 8
  buffer_chunks: 32
eval:  # 1,000 eval poses per object
  episodes_per_object: 1000
  worlds: 16384
pipeline:  # every object of the library
  library: default
  vision: true  # the vision branch too; its store holds a [1024, 3] float16 cloud per step (~6 KB), so
  # M = 1000 on 3,200 objects is ~2 TB: set vision_trajectories lower where disk is short
