"""Warp kernels of ugt (installed as ``ugt.kernels``): distances, observations, rewards, point clouds."""
