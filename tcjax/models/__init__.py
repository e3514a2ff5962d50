"""Flax NNX models of the paper's §3.2 (the PVH ConvNet, the TSP LSTM, the fusion layer) and
Tri-CPM's 2-D detector (§4.1, a Convolutional Pose Machine)."""

from tcjax.models.conv3d import patch_conv3d, winograd_conv3d
from tcjax.models.cpm import CPM
from tcjax.models.fusion import Fusion, average_fusion
from tcjax.models.pvh_net import PVHNet
from tcjax.models.temporal import TemporalLSTM

__all__ = ["CPM", "Fusion", "PVHNet", "TemporalLSTM", "average_fusion", "patch_conv3d",
           "winograd_conv3d"]
