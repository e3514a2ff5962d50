"""Flax NNX models of the paper's §3.2: the PVH ConvNet, the TSP LSTM and the fusion layer."""

from tcjax.models.conv3d import patch_conv3d, winograd_conv3d
from tcjax.models.fusion import Fusion, average_fusion
from tcjax.models.pvh_net import PVHNet
from tcjax.models.temporal import TemporalLSTM

__all__ = ["Fusion", "PVHNet", "TemporalLSTM", "average_fusion", "patch_conv3d",
           "winograd_conv3d"]
