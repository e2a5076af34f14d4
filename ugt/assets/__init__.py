"""Assets: the Shadow Hand (MJCF -> USD, keypoints) and the object library (procedural families, importers)."""
