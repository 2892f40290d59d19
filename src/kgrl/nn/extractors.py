"""Feature extractors of the paper's networks (appendix A.1.3)."""

from __future__ import annotations

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class MiniGridCNN(BaseFeaturesExtractor):
    """rl-starter-files' image encoder: conv 2x2 (16) - ReLU - max-pool 2x2 - conv 2x2 (32) - ReLU -
    conv 2x2 (64) - ReLU, flattened (64 features for the default 7x7 view).

    It reads MiniGrid's object/colour/state indices as numbers, not divided by 255 (policies built by
    kgrl set ``normalize_images=False``), channel-first ``(3, V, V)``.

    :param pool: use the max-pool. ``"auto"`` keeps it for views of at least 7 cells and drops it for
        smaller ones (a 5x5 view is too small for three 2x2 convolutions after a pool).
    """

    def __init__(self, observation_space: gym.spaces.Box, pool: bool | str = "auto"):
        channels, height, width = observation_space.shape
        if pool == "auto":
            pool = min(height, width) >= 7
        if min(height, width) < (7 if pool else 4):
            raise ValueError(
                f"MiniGridCNN needs a view of at least {7 if pool else 4} cells, got {height}x{width}; "
                "use a larger agent view"
            )
        layers: list[nn.Module] = [nn.Conv2d(channels, 16, 2), nn.ReLU()]
        if pool:
            layers.append(nn.MaxPool2d(2))
        layers += [nn.Conv2d(16, 32, 2), nn.ReLU(), nn.Conv2d(32, 64, 2), nn.ReLU(), nn.Flatten()]
        cnn = nn.Sequential(*layers)
        with th.no_grad():
            n_flat = int(cnn(th.zeros(1, *observation_space.shape)).shape[1])
        super().__init__(observation_space, features_dim=n_flat)
        self.cnn = cnn

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.cnn(observations)
