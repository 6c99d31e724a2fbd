"""Reusable layers: the relative interaction block, LaneGCN convolution, MLP blocks."""

from .lane_gcn import LaneAdjacency, LaneGCN, LaneGCNConv
from .mlp import MLP1, MLP2, MLP3
from .relative_interaction import RelativeInteraction

__all__ = ["RelativeInteraction", "LaneGCNConv", "LaneGCN", "LaneAdjacency", "MLP1", "MLP2", "MLP3"]
