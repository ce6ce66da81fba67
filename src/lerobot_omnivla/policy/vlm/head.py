"""The action head of the VLA (reference 2.4, `L1RegressionActionHead_idcat`) and a temporal-distance head.

The 32 action-slot states (B, 32, D) are grouped per waypoint (B, 8, 4D); the modality id is appended
as a raw number; an MLP-ResNet maps each waypoint's (4D + 1) features to (x, y, cos, sin) in normalised
waypoint units (metres / waypoint spacing). As in the reference there is no cumulative sum and no
normalisation of (cos, sin): the head regresses the plan directly.
"""

from __future__ import annotations

import torch
from torch import nn

from lerobot_omnivla import schema


class _ResidualBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.linear = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + torch.relu(self.linear(self.norm(x)))


class ActionHead(nn.Module):
    """(B, 32, D) slot states and (B,) modality ids -> (B, 8, 4) plan in normalised units."""

    def __init__(self, state_dim: int, hidden_dim: int, blocks: int = 2):
        super().__init__()
        features = schema.WAYPOINT_DIM * state_dim
        self.input_norm = nn.LayerNorm(features)
        self.input = nn.Linear(features + 1, hidden_dim)
        self.blocks = nn.Sequential(*[_ResidualBlock(hidden_dim) for _ in range(blocks)])
        self.output_norm = nn.LayerNorm(hidden_dim)
        self.output = nn.Linear(hidden_dim, schema.WAYPOINT_DIM)

    def forward(self, slots: torch.Tensor, modality_id: torch.Tensor) -> torch.Tensor:
        batch = slots.shape[0]
        x = self.input_norm(slots.reshape(batch, schema.NUM_WAYPOINTS, -1))
        modality = modality_id.to(x.dtype).view(batch, 1, 1).expand(-1, schema.NUM_WAYPOINTS, 1)
        x = torch.relu(self.input(torch.cat((x, modality), dim=-1)))
        return self.output(self.output_norm(self.blocks(x)))


class DistanceHead(nn.Module):
    """(B, 32, D) slot states -> (B, 1) steps to the goal (the edge model's temporal-distance output, so
    both backbones train with the same losses; the released VLA has no such head)."""

    def __init__(self, state_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(state_dim)
        self.linear = nn.Linear(state_dim, 1)

    def forward(self, slots: torch.Tensor) -> torch.Tensor:
        return self.linear(self.norm(slots.mean(dim=1)))
