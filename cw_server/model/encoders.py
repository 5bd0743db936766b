"""Per-modality encoders: one raw observation batch in, one LayerNorm-ed latent out.

Every encoder ends in a LayerNorm of width `latent_dim`, so visual and tactile latents
enter fusion on the same scale whatever their sensor. Inputs arrive already normalised
where the modality has dataset statistics (point cloud, force field, tactile depth; see
`world_model.Normaliser`); images are scaled here by the fixed factor 1/255.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cw_client.shared.modalities import FORCE_FIELD_SHAPE, POINTCLOUD

from .config import ModelConfig

FORCE_CHANNELS = 3  # [normal, shear_x, shear_y]
POINT_CHANNELS = 6  # XYZ + RGB


class ResidualBlock(nn.Module):
    """IMPALA residual block: relu(x + conv(relu(conv(x))))."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.conv2(F.relu(self.conv1(x))))


class ImpalaStack(nn.Module):
    """conv3x3 -> maxpool(3, stride 2) -> two residual blocks: halves the resolution."""

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, channels, 3, padding=1)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        self.blocks = nn.Sequential(ResidualBlock(channels), ResidualBlock(channels))

    def forward(self, x: Tensor) -> Tensor:
        return self.blocks(self.pool(self.conv(x)))


def pooled_size(size: int, stacks: int) -> int:
    """Side length after `stacks` maxpools of (3, stride 2, padding 1): ceil(size / 2) each."""
    for _ in range(stacks):
        size = (size + 1) // 2
    return size


class ImageEncoder(nn.Module):
    """IMPALA CNN (EB-JEPA) for wrist/front RGB, tactile RGB and tactile depth.

    Takes the raw layout (B, H, W, C) or (B, H, W) for one-channel depth; uint8 is
    scaled to [0, 1]; images of another size are resized (bilinear, antialiased) to the
    configured square, so the 320x240 gel images share the camera encoder's geometry.
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...], image_size: int, latent_dim: int) -> None:
        super().__init__()
        self.image_size = image_size
        channels = (in_channels,) + tuple(widths)
        self.stacks = nn.Sequential(*(ImpalaStack(c_in, c_out)
                                      for c_in, c_out in zip(channels, channels[1:], strict=False)))
        side = pooled_size(image_size, len(widths))
        self.project = nn.Linear(widths[-1] * side * side, latent_dim)
        self.norm = nn.LayerNorm(latent_dim)

    def prepare(self, images: Tensor) -> Tensor:
        """Raw batch -> float (B, C, S, S) in the module's dtype."""
        x = images.unsqueeze(-1) if images.dim() == 3 else images
        dtype = self.project.weight.dtype
        x = x.to(dtype) / 255.0 if x.dtype == torch.uint8 else x.to(dtype)
        x = x.permute(0, 3, 1, 2)
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear",
                              align_corners=False, antialias=True)
        return x.contiguous()

    def forward(self, images: Tensor) -> Tensor:
        features = F.relu(self.stacks(self.prepare(images)))
        return self.norm(self.project(features.flatten(1)))


class PointNetEncoder(nn.Module):
    """DP3-style PointNet: per-point MLP with LayerNorm+ReLU, max-pool, linear + LayerNorm.

    The max-pool makes the latent invariant to point order, which matters because the
    1,024 points are a random subsample of the front RGB-D cloud.
    """

    def __init__(self, widths: tuple[int, ...], latent_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for w_in, w_out in zip((POINT_CHANNELS,) + tuple(widths), widths, strict=False):
            layers += [nn.Linear(w_in, w_out), nn.LayerNorm(w_out), nn.ReLU()]
        self.point_mlp = nn.Sequential(*layers)
        self.project = nn.Linear(widths[-1], latent_dim)
        self.norm = nn.LayerNorm(latent_dim)

    def forward(self, points: Tensor) -> Tensor:
        """points: (B, N, 6) normalised XYZRGB."""
        features = self.point_mlp(points.to(self.project.weight.dtype)).amax(dim=1)
        return self.norm(self.project(features))


class ForceFieldEncoder(nn.Module):
    """TacFF encoder: shared per-taxel MLP, spatial aggregation that keeps the layout, projection.

    The per-taxel MLP (3 -> taxel_dim -> taxel_dim) treats every taxel alike; a stride-2
    3x3 convolution then mixes neighbouring taxels and halves the 10x14 grid to 5x7, and
    the flattened grid is projected, so where on the gel a force acts stays in the latent
    (a global pool would discard it). At paper size this encoder has ~1.2M parameters.
    """

    def __init__(self, taxel_dim: int, latent_dim: int) -> None:
        super().__init__()
        self.taxel_mlp = nn.Sequential(
            nn.Linear(FORCE_CHANNELS, taxel_dim), nn.ReLU(), nn.Linear(taxel_dim, taxel_dim), nn.ReLU())
        self.aggregate = nn.Conv2d(taxel_dim, taxel_dim, 3, stride=2, padding=1)
        rows, cols = (pooled_size(side, 1) for side in FORCE_FIELD_SHAPE)
        self.project = nn.Linear(taxel_dim * rows * cols, latent_dim)
        self.norm = nn.LayerNorm(latent_dim)

    def forward(self, field: Tensor) -> Tensor:
        """field: (B, rows, cols, 3) normalised forces."""
        taxels = self.taxel_mlp(field.to(self.project.weight.dtype))  # (B, rows, cols, taxel_dim)
        grid = F.relu(self.aggregate(taxels.permute(0, 3, 1, 2)))
        return self.norm(self.project(grid.flatten(1)))


def visual_encoder(config: ModelConfig) -> nn.Module:
    """The encoder for config.visual."""
    if config.visual == POINTCLOUD:
        return PointNetEncoder(config.pointnet_widths, config.latent_dim)
    return ImageEncoder(3, config.cnn_widths, config.image_size, config.latent_dim)


TACTILE_IMAGE_CHANNELS = {"rgb": 3, "depth": 1}


def tactile_encoder(config: ModelConfig) -> nn.Module | None:
    """The encoder shared by every finger for config.tactile, or None without touch."""
    if config.tactile == "none":
        return None
    if config.tactile == "force_field":
        return ForceFieldEncoder(config.taxel_dim, config.latent_dim)
    return ImageEncoder(TACTILE_IMAGE_CHANNELS[config.tactile], config.cnn_widths, config.image_size,
                        config.latent_dim)
