"""Point-cloud encoders: the S-Encoder (complete clouds) and the V-Encoder (partial clouds, distilled).

Both are the same PointNet-style autoencoder (``ugt.encoders.model``), trained with one Chamfer distance
(``ugt.encoders.chamfer``) by ``ugt.encoders.train`` (``ugt encoder train | eval | features``). V-Encoder
pairs come from ``ugt.encoders.pairs`` (``ugt encoder pairs``: a vision rollout store, or rendered from a
library's settled poses without teachers).
"""

from ugt.encoders.chamfer import chamfer_distance
from ugt.encoders.model import PointCloudAutoencoder, SEncoder, VEncoder, centre, make_model, prepare
from ugt.encoders.train import (EncoderConfig, encode_clouds, encode_library, evaluate, evaluate_pairs,
                                library_clouds, load_encoder, load_pairs, read_log, train)

__all__ = ["chamfer_distance", "PointCloudAutoencoder", "SEncoder", "VEncoder", "centre", "prepare",
           "make_model", "EncoderConfig", "train", "evaluate", "evaluate_pairs", "encode_library", "encode_clouds",
           "load_encoder", "load_pairs", "library_clouds", "read_log"]
