"""Project-authored data files (hand keypoints, q_open, scene constants); installed as ugt.resources."""
