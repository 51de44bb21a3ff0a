"""DD-MARL's network (Brittain & Wei 2019, the paper's third benchmark), adapted to our state.

What follows their design: one policy shared by every aircraft, over the ownship state and
the N closest intruders, whose intruder encoder feeds two fully connected layers of 256 and
is trained with PPO (optionally on their conflict-only reward, ``reward="conflict_only"``).
What is adapted: their intruders are described in their own units; ours are the
environment's neighbour features (distance, range rate, altitude difference), and the
encoder is a permutation-invariant attention pooling (each intruder embedded together with
the ownship, weighted by a learned score, summed), since the order of the nearest aircraft
carries no meaning here.
"""

from __future__ import annotations

import torch
from torch import nn

from torchrl_atc.modules.ppo import mlp


class IntruderEncoderNet(nn.Module):
    """(ownship [..., d_own], intruders [..., N, d_int]) → [..., out_features]."""

    def __init__(self, own_features: int, intruder_features: int, out_features: int, hidden: int = 256, embed: int = 64):
        super().__init__()
        self.own = nn.Sequential(nn.Linear(own_features, embed), nn.Tanh())
        self.intruder = nn.Sequential(nn.Linear(own_features + intruder_features, embed), nn.Tanh())
        self.score = nn.Linear(embed, 1)
        self.head = mlp(2 * embed, out_features, hidden)

    def forward(self, own: torch.Tensor, intruders: torch.Tensor) -> torch.Tensor:
        pairs = torch.cat((own.unsqueeze(-2).expand(*intruders.shape[:-1], own.shape[-1]), intruders), dim=-1)
        embedded = self.intruder(pairs)  # [..., N, embed]
        weights = torch.softmax(self.score(embedded).squeeze(-1), dim=-1)
        pooled = (weights.unsqueeze(-1) * embedded).sum(-2)
        return self.head(torch.cat((self.own(own), pooled), dim=-1))
