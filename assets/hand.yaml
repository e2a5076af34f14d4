# The Shadow Hand as ugt uses it: joint order, actuation, keypoints and start pose.
# Read by ugt.assets.hand.hand_spec(); tests/test_hand.py checks every entry against the converted MJCF/USD.
# Source model: the OpenAI Shadow Hand MJCF shipped by gymnasium-robotics (Apache-2.0, see LICENSE.md
# beside the converted files), re-rooted at the palm (no forearm, no wrist joints). Names drop "robot0:".

# The 22 finger joints in the order every ugt array uses (observations, q_open, joint limits):
# FF3..0, MF3..0, RF3..0, LF4..0, TH4..0. Limits [rad] are the MJCF ranges (reference.md, "Shadow Hand").
joints:
  - [FFJ3, -0.349, 0.349]
  - [FFJ2, 0.0, 1.571]
  - [FFJ1, 0.0, 1.571]
  - [FFJ0, 0.0, 1.571]
  - [MFJ3, -0.349, 0.349]
  - [MFJ2, 0.0, 1.571]
  - [MFJ1, 0.0, 1.571]
  - [MFJ0, 0.0, 1.571]
  - [RFJ3, -0.349, 0.349]
  - [RFJ2, 0.0, 1.571]
  - [RFJ1, 0.0, 1.571]
  - [RFJ0, 0.0, 1.571]
  - [LFJ4, 0.0, 0.785]
  - [LFJ3, -0.349, 0.349]
  - [LFJ2, 0.0, 1.571]
  - [LFJ1, 0.0, 1.571]
  - [LFJ0, 0.0, 1.571]
  - [THJ4, -1.047, 1.047]
  - [THJ3, 0.0, 1.222]
  - [THJ2, -0.209, 0.209]
  - [THJ1, -0.524, 0.524]
  - [THJ0, -1.571, 0.0]

# The 18 actuated joints in action order (action dims 6..23; dims 0..5 are wrist force/torque).
# Same order as the MJCF's <actuator> block. The J0 of FF/MF/RF/LF are passive (see couplings).
actuated: [FFJ3, FFJ2, FFJ1, MFJ3, MFJ2, MFJ1, RFJ3, RFJ2, RFJ1,
           LFJ4, LFJ3, LFJ2, LFJ1, THJ4, THJ3, THJ2, THJ1, THJ0]

# Tendon couplings, as mimic relations follower = offset + coef * leader.
# The MJCF spells each one as a fixed tendon 0.00705*J0 - 0.00805*J1 in [-0.001, 0.001]
# (J0 ~ 1.14*J1 with +-0.14 rad slack). We use coef 1.0: the real hand couples J0 and J1 ~1:1,
# and 1.14 would drive J0 into its 1.571 limit once J1 > 1.376.
couplings:
  - {follower: FFJ0, leader: FFJ1, coef: 1.0, offset: 0.0}
  - {follower: MFJ0, leader: MFJ1, coef: 1.0, offset: 0.0}
  - {follower: RFJ0, leader: RFJ1, coef: 1.0, offset: 0.0}
  - {follower: LFJ0, leader: LFJ1, coef: 1.0, offset: 0.0}

palm: palm
fingertips: [ffdistal, mfdistal, rfdistal, lfdistal, thdistal]

# Open-hand reference pose for R_o (reference.md, "Reward"), in the joint order above.
q_open: [0.1, 0.0, 0.6, 0.0,   0.0, 0.0, 0.6, 0.0,   -0.1, 0.0, 0.6, 0.0,
         0.0, -0.2, 0.0, 0.6, 0.0,   0.0, 1.2, 0.0, -0.2, 0.0]

# The 36 hand points: [body, x, y, z], the offset [m] in that body's frame.
# Palm frame: +z runs from the wrist to the knuckles, +x towards the thumb/index side,
# -y is the palm's inner face (fingers flex towards -y); the palm box face is at y = -0.0111.
# Finger links run along their +z axis.
keypoints:
  # --- 17 body origins: the palm and each finger's links down to the distal ---
  # (knuckle/proximal, thbase/thproximal and thhub/thmiddle share origins, so one of each pair is listed)
  - [palm,         0.0, 0.0, 0.0]
  - [ffproximal,   0.0, 0.0, 0.0]
  - [ffmiddle,     0.0, 0.0, 0.0]
  - [ffdistal,     0.0, 0.0, 0.0]
  - [mfproximal,   0.0, 0.0, 0.0]
  - [mfmiddle,     0.0, 0.0, 0.0]
  - [mfdistal,     0.0, 0.0, 0.0]
  - [rfproximal,   0.0, 0.0, 0.0]
  - [rfmiddle,     0.0, 0.0, 0.0]
  - [rfdistal,     0.0, 0.0, 0.0]
  - [lfmetacarpal, 0.0, 0.0, 0.0]
  - [lfproximal,   0.0, 0.0, 0.0]
  - [lfmiddle,     0.0, 0.0, 0.0]
  - [lfdistal,     0.0, 0.0, 0.0]
  - [thproximal,   0.0, 0.0, 0.0]
  - [thmiddle,     0.0, 0.0, 0.0]
  - [thdistal,     0.0, 0.0, 0.0]
  # --- 7 points on the palm's inner face (y = -0.011) ---
  - [palm,  0.011, -0.011, 0.038]   # palm centre
  - [palm,  0.033, -0.011, 0.075]   # below the index knuckle
  - [palm,  0.011, -0.011, 0.075]   # below the middle knuckle
  - [palm, -0.011, -0.011, 0.075]   # below the ring knuckle
  - [palm,  0.030, -0.011, 0.005]   # heel, thumb side
  - [palm, -0.005, -0.011, 0.005]   # heel, centre
  - [palm, -0.032, -0.011, 0.020]   # heel, little-finger side
  # --- 12 points along links (~2 cm along the link axis) ---
  - [ffproximal,   0.0, 0.0, 0.020]
  - [mfproximal,   0.0, 0.0, 0.020]
  - [rfproximal,   0.0, 0.0, 0.020]
  - [lfproximal,   0.0, 0.0, 0.020]
  - [lfmetacarpal, -0.0085, 0.0, 0.022]  # halfway to the lf knuckle (the link runs along (-0.017, 0, 0.044))
  - [thproximal,   0.0, 0.0, 0.020]
  - [thmiddle,     0.0, 0.0, 0.016]      # thmiddle is 3.2 cm long: its midpoint
  - [ffdistal,     0.0, 0.0, 0.020]      # fingertips (the capsule tip is at ~0.031)
  - [mfdistal,     0.0, 0.0, 0.020]
  - [rfdistal,     0.0, 0.0, 0.020]
  - [lfdistal,     0.0, 0.0, 0.020]
  - [thdistal,     0.0, 0.0, 0.020]

# Palm-down start: the palm root (free joint) at 0.2 m above the table top (z = 0.8).
# Rotation +90 deg about world x (the authors' euler_xyz (1.57, 0, 0) in Isaac Gym's z-up frame):
# palm -y (inner face) -> world -z (faces the table), palm +z (fingers) -> world -y (horizontal),
# thumb side (+x) stays world +x. Position is the authors' (0, 0.08, 0.8): knuckles end up near y = -0.015.
start_pos: [0.0, 0.08, 0.8]
start_quat_xyzw: [0.7071068, 0.0, 0.0, 0.7071068]
