# The embedded default library: 18 seen families x (11 train + 2 unseen-object test) + 6 held-out families x 7.
# = 198 train, 36 test_seen_category, 42 test_unseen_category objects. Deterministic from the seed.
seed: 0
seen_families: [box, cylinder, sphere, capsule, cone, ellipsoid, superquadric, convex_hull, bottle,
                mug, bowl, torus, l_shape, wedge, prism, frustum, dumbbell, star_prism]
unseen_families: [t_shape, pyramid, tube, cross, u_shape, egg]
train_per_family: 11
test_seen_per_family: 2
test_unseen_per_family: 7
min_size: 0.04
max_size: 0.15
cloud_points: 1024
density: 500.0
coacd_threshold: 0.08
coacd_max_hulls: 16
