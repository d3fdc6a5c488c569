"""The pushing Q-network: fully convolutional over the colour and depth heightmaps, one output
map per push direction, computed by rotating the input (VPG's design).

For direction k (angle t = k * 22.5 degrees, see pushdqn.actions) the heightmaps are rotated so
that pushing along k becomes pushing along the image's +column axis; the trunks and head see
every direction the same way (weights are shared across directions); the output map is rotated
back. All 16 rotations run as one batch. The heightmaps are zero-padded from 224 to 320 cells
first (320 > 224 * sqrt 2), so no rotation cuts off a corner of the workspace.

Trunks: `light` (a few strided and dilated convolutions with GroupNorm: the CPU default) and
`densenet121` (VPG's two DenseNet-121 trunks, built with weights=None: nothing is downloaded,
they train from scratch; their BatchNorm layers are torchvision's).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from pushdqn.actions import N_DIRECTIONS, direction_angle_rad

Trunk = Literal["light", "densenet121"]
HEIGHT_SCALE_M = 0.1  # depth heightmaps are divided by this (heaps are a few cm high)
COLOUR_MEAN = 0.5


def memory_format(channels_last: bool, device: torch.device) -> torch.memory_format:
    """The Q-network's layout: channels_last on the CPU when asked, where oneDNN runs the light
    trunk's bf16 convolutions about a third faster; bf16 rounds differently in each layout, so
    a network acts in the layout it trained in."""
    if channels_last and device.type == "cpu":
        return torch.channels_last
    return torch.contiguous_format


def padded_side(side: int) -> int:
    """The smallest multiple of 32 that holds the side's diagonal."""
    return int(math.ceil(side * math.sqrt(2) / 32.0) * 32)


def rotation_theta(direction: int) -> torch.Tensor:
    """affine_grid matrix (2 x 3) whose sampling maps the canonical frame (push along +column)
    onto direction k. Image coordinates: x = column (right), y = row (down); direction k's step
    is (cos t, -sin t) there, and theta maps (1, 0) onto it."""
    t = direction_angle_rad(direction)
    c, s = math.cos(t), math.sin(t)
    return torch.tensor([[c, s, 0.0], [-s, c, 0.0]])


# 64 keys: a training step asks for the 16-direction set both ways, each single direction
# both ways (the target network's evaluation) and a few replay batches' directions.
@functools.lru_cache(maxsize=64)
def rotation_grid(
    directions: tuple[int, ...], inverse: bool, height: int, width: int, device: torch.device
) -> torch.Tensor:
    """grid_sample's sampling grid (N x H x W x 2, float32) of each direction's rotation.
    Cached: a forward pass rotates by the same few direction sets at the same sizes every time,
    and building a 16 x 320 x 320 grid costs about a tenth of a light-trunk forward on the CPU.
    Built with autocast off: affine_grid is a batched matmul, which bf16 autocast would round to
    steps of 2^-7 of the half-width (over a pixel at 320 cells)."""
    thetas = torch.stack([rotation_theta(k) for k in directions]).to(device, torch.float32)
    if inverse:
        # The inverse of a rotation is its transpose.
        thetas = torch.cat([thetas[:, :, :2].transpose(1, 2), thetas[:, :, 2:]], dim=2)
    size = [len(directions), 1, height, width]
    with torch.autocast(device.type, enabled=False):
        return F.affine_grid(thetas, size, align_corners=False)


def rotate(images: torch.Tensor, directions: Sequence[int], inverse: bool = False) -> torch.Tensor:
    """Rotate images (N x C x H x W, one direction each) into their canonical frame, or back
    (`inverse`). Bilinear, zeros outside."""
    grid = rotation_grid(tuple(directions), inverse, *images.shape[-2:], images.device)
    # Resampled in float32 whatever the input's dtype (bf16 under autocast).
    return F.grid_sample(
        images.float(),
        grid,
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    ).to(images.dtype)


NORM_GROUPS = 8


def _norm(channels: int) -> nn.GroupNorm:
    # GroupNorm, not BatchNorm: an update sees one state (batch statistics of one image) while
    # acting and labelling run in eval mode (running statistics), so BatchNorm would give the
    # network that is trained and the one that acts and labels two different normalisations.
    return nn.GroupNorm(NORM_GROUPS, channels)


def _conv_norm_relu(c_in: int, c_out: int, stride: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        _norm(c_out),
        nn.ReLU(inplace=True),
    )


class LightTrunk(nn.Module):
    """Stride-8 features, 64 channels: cheap enough for training on two CPU cores. The two
    dilated layers widen the receptive field from 43 to 139 cells (28 cm at 2 mm per cell), so
    the value of a push start sees the whole 10 cm path ahead and the heap around it."""

    stride = 8
    out_channels = 64

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            _conv_norm_relu(in_channels, 32, 2),
            _conv_norm_relu(32, 32, 1),
            _conv_norm_relu(32, 64, 2),
            _conv_norm_relu(64, 64, 1),
            _conv_norm_relu(64, 64, 2),
            _conv_norm_relu(64, 64, 1),
            _conv_norm_relu(64, 64, 1, dilation=2),
            _conv_norm_relu(64, 64, 1, dilation=4),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


class DenseNetTrunk(nn.Module):
    """torchvision's DenseNet-121 features (stride 32, 1024 channels), untrained."""

    stride = 32
    out_channels = 1024

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        from torchvision.models import densenet121

        self.features = densenet121(weights=None).features
        if in_channels != 3:
            self.features.conv0 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.features(x))


TRUNKS = {"light": LightTrunk, "densenet121": DenseNetTrunk}


class PushQNet(nn.Module):
    """Q(s, a) for every push a = (direction, row, col): output N x 16 x H x W."""

    def __init__(self, trunk: Trunk = "light", head_channels: int = 64) -> None:
        super().__init__()
        if trunk not in TRUNKS:
            raise ValueError(f"unknown trunk '{trunk}': use one of {sorted(TRUNKS)}")
        self.colour_trunk = TRUNKS[trunk](3)
        self.depth_trunk = TRUNKS[trunk](1)
        features = 2 * self.colour_trunk.out_channels
        self.head = nn.Sequential(
            _norm(features),
            nn.ReLU(inplace=True),
            nn.Conv2d(features, head_channels, 1, bias=False),
            _norm(head_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(head_channels, 1, 1),
        )

    @staticmethod
    def normalise(
        colour: torch.Tensor, height_m: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 N x H x W x 3 colour and N x H x W heights (metres) -> network inputs."""
        c = colour.permute(0, 3, 1, 2).float() / 255.0 - COLOUR_MEAN
        d = height_m.unsqueeze(1).float() / HEIGHT_SCALE_M
        return c, d

    def canonical_q(self, colour: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Q maps of already-rotated, padded inputs: N x 1 x P x P (push along +column)."""
        features = torch.cat([self.colour_trunk(colour), self.depth_trunk(depth)], dim=1)
        q = self.head(features)
        return F.interpolate(q, size=colour.shape[-2:], mode="bilinear", align_corners=False)

    def forward(
        self,
        colour: torch.Tensor,
        height_m: torch.Tensor,
        directions: Sequence[int] | None = None,
    ) -> torch.Tensor:
        """Q for each image (colour N x H x W x 3 uint8, heights N x H x W) and each of
        `directions` (default all 16), as N x len(directions) x H x W float32."""
        directions = list(range(N_DIRECTIONS)) if directions is None else list(directions)
        n, side = colour.shape[0], colour.shape[1]
        pad = (padded_side(side) - side) // 2
        c, d = self.normalise(colour, height_m)
        c = F.pad(c, (pad, pad, pad, pad))
        d = F.pad(d, (pad, pad, pad, pad))
        # One batch of n * len(directions) rotated inputs, image-major.
        ks = [k for _ in range(n) for k in directions]
        c = rotate(c.repeat_interleave(len(directions), 0), ks)
        d = rotate(d.repeat_interleave(len(directions), 0), ks)
        q = rotate(self.canonical_q(c, d), ks, inverse=True)
        q = q[:, 0, pad : pad + side, pad : pad + side]
        return q.reshape(n, len(directions), side, side).float()
