"""Feature extractors of the paper's networks (appendix A.1.3)."""

from __future__ import annotations

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn import functional as F


class _MaxPool2x2(th.autograd.Function):
    """2x2 max-pooling, stride 2, on channels-last memory, with the gradient scattered back by index."""

    @staticmethod
    def forward(ctx: th.autograd.function.FunctionCtx, x: th.Tensor) -> th.Tensor:
        y, index = F.max_pool2d(x.contiguous(memory_format=th.channels_last), 2, return_indices=True)
        ctx.save_for_backward(index.contiguous())
        ctx.input_shape = x.shape  # type: ignore[attr-defined]
        return y.contiguous()

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad: th.Tensor) -> th.Tensor:
        (index,) = ctx.saved_tensors  # type: ignore[attr-defined]
        b, c, h, w = ctx.input_shape  # type: ignore[attr-defined]
        # The windows do not overlap, so each input cell gets at most one output's gradient: a scatter.
        out = grad.new_zeros(b, c, h * w)
        out.scatter_(2, index.flatten(2), grad.contiguous().flatten(2))
        return out.view(b, c, h, w)


class MaxPool2x2(nn.Module):
    """``nn.MaxPool2d(2)`` with the same outputs and gradients, bit for bit, and faster on the CPU.

    PyTorch's CPU pooling kernel is several times faster on channels-last memory than on channel-first
    for the CNN's small maps at PPO's minibatch size. It chooses the first maximum of a window on either
    layout, so the indices, and the gradient routed by them, agree (tests/unit/test_fast_paths.py). The output
    is channel-first again, so the next convolution sees the layout it always saw.
    """

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() != 4:
            raise ValueError(f"MaxPool2x2 takes a batch of maps (B, C, H, W), got shape {tuple(x.shape)}")
        if x.requires_grad and th.is_grad_enabled():
            return _MaxPool2x2.apply(x)
        return F.max_pool2d(x.contiguous(memory_format=th.channels_last), 2).contiguous()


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
            layers.append(MaxPool2x2())
        layers += [nn.Conv2d(16, 32, 2), nn.ReLU(), nn.Conv2d(32, 64, 2), nn.ReLU(), nn.Flatten()]
        cnn = nn.Sequential(*layers)
        with th.no_grad():
            n_flat = int(cnn(th.zeros(1, *observation_space.shape)).shape[1])
        super().__init__(observation_space, features_dim=n_flat)
        self.cnn = cnn

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.cnn(observations)
