# The embedded default library: 18 seen families x (11 train + 2 unseen-object test) + 6 held-out families x 7.
# = 198 train, 36 test_seen_category, 42 test_unseen_category objects. Deterministic from the seed.
seed: 0
seen_families: [box, cylinder, sphere, capsule, cone, ellipsoid, superquadric, convex_hull, bottle,
                mug, bowl, torus, l_shape, wedge, prism, frustum, dumbbell, star_prism]
unseen_families: [t_shape, pyramid, tube, cross, u_shape, egg]
train_per_family: 11
test_seen_per_family: 2
test_unseen_per_family: 7
# Largest extent 11.6-15 cm (sessions 1-24: 4-15 cm). 11.6 cm is the paper's smallest object (scale 0.06 of
# a unit mesh, reference.md). Below it this hand could not lift the thin objects: of 675 scripted grasps, 2 held
# the 2 cm-wide bottle_000 and 2 the 1.3 cm-thick L-shape at the goal; at 11.6-15 cm, 371 and 115. The paper's
# largest (~29 cm) is not taken: solid objects that size weigh 1-3 kg at density 500 (none of 675 grasps lifts
# the 2-3 kg ones), and they stand up to 27 cm tall, into the hand, which starts 19-20 cm above the table.
# The cost: box_000 grows from 323 to 824 g, and the scripted grasp that held it 519 times holds it 0 times
# (docs/results/logs/object_size_grasp_cpu.log).
min_size: 0.116
max_size: 0.15
cloud_points: 1024
density: 500.0
coacd_threshold: 0.08
coacd_max_hulls: 16
