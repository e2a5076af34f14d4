# A tiny library for tests and the smoke preset: a few families, one or two objects each.
seed: 0
seen_families: [box, cylinder, sphere, mug]
unseen_families: [t_shape]
train_per_family: 2
test_seen_per_family: 1
test_unseen_per_family: 1
min_size: 0.05
max_size: 0.10
cloud_points: 1024
density: 500.0
coacd_threshold: 0.1
coacd_max_hulls: 8
