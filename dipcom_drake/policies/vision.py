"""Image encoders: resize, crop, backbone (ResNet18 with GroupNorm or a small CNN), keypoints.

    images (N, To, 3, H, W) in [0, 1]
      -> resize to resize_shape (optional, bilinear, antialiased)
      -> crop to crop_shape: random per sample in training (same window for its To frames),
         centred at inference
      -> x * 2 - 1 (centred)
      -> backbone feature map (N*To, C, h, w)
      -> spatial softmax: expected (x, y) of K keypoints -> (N*To, 2K)
      -> Linear -> (N, To, d_model)            one token per camera and step

No BatchNorm anywhere (GroupNorm instead): batch statistics would differ between training and
the batch-of-one inference, and EMA weights do not average them.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torch import nn


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(num_groups=max(1, channels // 16), num_channels=channels)


def resnet18_groupnorm() -> nn.Module:
    """torchvision ResNet18, random init (``weights=None``), GroupNorm, no pooling/fc head."""
    net = torchvision.models.resnet18(weights=None, norm_layer=_group_norm)
    return nn.Sequential(*list(net.children())[:-2])  # drop avgpool and fc


class SmallCNN(nn.Module):
    """A small GroupNorm CNN (about 0.28 M parameters with the default widths).

    Layer i: 3x3 conv (5x5 for the first), stride 2 on layers 0, 1 and 3, GroupNorm(8), then
    the activation (Mish, or SiLU: on 2 CPU cores Mish's forward and backward took a quarter
    of a `cpu`-preset DIPCOM training step, SiLU less than half of that).
    A 64x64 crop becomes an 8x8 feature map.
    """

    ACTIVATIONS = {"mish": nn.Mish, "silu": nn.SiLU, "relu": nn.ReLU}

    def __init__(self, channels: tuple[int, ...] = (32, 64, 64, 128, 128), activation: str = "mish"):
        super().__init__()
        if activation not in self.ACTIVATIONS:
            raise ValueError(f"small_cnn activation must be one of {sorted(self.ACTIVATIONS)}, got {activation!r}")
        layers = []
        c_in = 3
        for i, c in enumerate(channels):
            k = 5 if i == 0 else 3
            stride = 2 if i in (0, 1, 3) else 1
            layers += [
                nn.Conv2d(c_in, c, k, stride=stride, padding=k // 2, bias=False),
                nn.GroupNorm(min(8, c), c),
                self.ACTIVATIONS[activation](),
            ]
            c_in = c
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class SpatialSoftmax(nn.Module):
    """Keypoints of Levine et al.: a 1x1 conv to K maps, softmax over pixels, expected (x, y).

    Output (N, 2K) with coordinates in [-1, 1].
    """

    def __init__(self, in_channels: int, height: int, width: int, num_keypoints: int):
        super().__init__()
        self.keypoint_conv = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)
        xs, ys = np.meshgrid(np.linspace(-1.0, 1.0, width), np.linspace(-1.0, 1.0, height))
        grid = np.stack([xs.reshape(-1), ys.reshape(-1)], axis=1)  # (h*w, 2)
        self.register_buffer("pos_grid", torch.as_tensor(grid, dtype=torch.float32))
        self.num_keypoints = num_keypoints

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        n = features.shape[0]
        logits = self.keypoint_conv(features).flatten(2)  # (N, K, h*w)
        attention = torch.softmax(logits, dim=-1)
        keypoints = attention @ self.pos_grid  # (N, K, 2)
        return keypoints.reshape(n, 2 * self.num_keypoints)


def crop_images(images: torch.Tensor, crop_hw: tuple[int, int], random: bool) -> torch.Tensor:
    """(N, T, C, H, W) -> (N, T, C, h, w); random crops are per sample, shared by its T frames."""
    n, t, c, H, W = images.shape
    h, w = crop_hw
    if (h, w) == (H, W):
        return images
    if not random:
        top, left = (H - h) // 2, (W - w) // 2
        return images[..., top : top + h, left : left + w]
    device = images.device
    top = torch.randint(0, H - h + 1, (n,), device=device)
    left = torch.randint(0, W - w + 1, (n,), device=device)
    rows = (top[:, None] + torch.arange(h, device=device))[:, None, None, :, None]  # (N,1,1,h,1)
    cols = (left[:, None] + torch.arange(w, device=device))[:, None, None, None, :]  # (N,1,1,1,w)
    batch = torch.arange(n, device=device)[:, None, None, None, None]
    return images[batch, torch.arange(t, device=device)[None, :, None, None, None],
                  torch.arange(c, device=device)[None, None, :, None, None], rows, cols]


class ImageEncoder(nn.Module):
    """One camera: resize, crop, backbone, spatial softmax, projection to one d_model token.

    ``channels_last`` (a run-time switch, not saved) feeds the backbone channels_last tensors.
    """

    channels_last: bool = False

    def __init__(
        self,
        backbone: str,
        image_hw: tuple[int, int],
        resize_shape: tuple[int, int] | None,
        crop_shape: tuple[int, int] | None,
        num_keypoints: int,
        d_model: int,
        small_cnn_channels: tuple[int, ...] = (32, 64, 64, 128, 128),
        small_cnn_activation: str = "mish",
    ):
        super().__init__()
        self.resize_shape = tuple(resize_shape) if resize_shape else None
        in_hw = self.resize_shape or tuple(image_hw)
        self.crop_shape = tuple(crop_shape) if crop_shape else tuple(in_hw)
        if backbone == "resnet18":
            self.backbone = resnet18_groupnorm()
        elif backbone == "small_cnn":
            self.backbone = SmallCNN(small_cnn_channels, small_cnn_activation)
        else:
            raise ValueError(f"unknown backbone {backbone!r}")
        with torch.no_grad():
            fmap = self.backbone(torch.zeros(1, 3, *self.crop_shape))
        _, c, h, w = fmap.shape
        self.pool = SpatialSoftmax(c, h, w, num_keypoints)
        self.out = nn.Linear(2 * num_keypoints, d_model)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """(N, T, 3, H, W) in [0, 1] -> (N*T, 3, h, w) centred; random crop when training."""
        n, t = images.shape[:2]
        if self.resize_shape and tuple(images.shape[-2:]) != self.resize_shape:
            flat = F.interpolate(images.flatten(0, 1), size=self.resize_shape, mode="bilinear",
                                 align_corners=False, antialias=True)
            images = flat.unflatten(0, (n, t))
        images = crop_images(images, self.crop_shape, random=self.training)
        return images.flatten(0, 1) * 2.0 - 1.0

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(N, T, 3, H, W) -> (N, T, d_model)."""
        n, t = images.shape[:2]
        x = self.preprocess(images)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.pool(self.backbone(x))
        return self.out(x).unflatten(0, (n, t))
