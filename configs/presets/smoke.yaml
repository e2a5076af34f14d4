# smoke: every stage for real on 2 CPU cores in minutes; its numbers mean nothing.
# The task is made easy on purpose (goal just above the table, 10 cm success radius, 32-step episodes) so
# that untrained teachers still "succeed" and rollout, the student and evaluation get data to work on.
pipeline:
  library: default
  train_objects: 2
  test_seen_objects: 1
  test_unseen_objects: 1
  # The vision branch (vision rollout, V-Encoder, vision student, its eval) runs too, with the 64-px cameras
  # of rollout.cameras: 32 s of the 5-minute smoke run on the 2-core CPU (docs/results/smoke_pipeline_cpu.json).
  # `ugt pipeline --preset smoke --no-vision` skips it.
  vision: true
env: &smoke_env
  episode_length: 32
  goal: [0.0, 0.0, 0.65]
  reward:
    success_threshold: 0.1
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
teach:  # tiny MLPs, a few iterations: checks the loop, learns nothing
  worlds: 4
  iterations: 3
  num_steps_per_env: 8
  checkpoint_every: 1
  model:
    hidden_dims: [64, 64]
  eval_episodes: 4
  eval_worlds: 4
  device: cpu
  env: *smoke_env
rollout:
  trajectories_per_object: 2
  worlds: 4
  chunk_steps: 512
  device: cpu
  cameras:  # used only by a vision rollout (`--vision`); 64 px keeps CPU rendering cheap (few points)
    resolution: 64
student:  # a tiny student, a few steps on the CPU: checks the loop, learns nothing
  blocks: 1
  d_model: 32
  heads: 2
  ffn: 64
  head_dims: [64, 64]
  batch_size: 64
  steps: 20
  checkpoint_every: 10
  log_every: 5
  device: cpu
distill:
  buffer_chunks: 2
eval:
  episodes_per_object: 2
  worlds: 8
  episode_length: 32  # as the smoke teachers' episodes
  diversity_trajectories: 2
  device: cpu
