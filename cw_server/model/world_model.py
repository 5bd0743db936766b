"""The reference latent world model: encoders -> fusion -> GRU predictor, built from a ModelConfig.

Latent layout (what `encode` returns and `step` propagates):
  * no touch: z = visual latent (latent_dim);
  * with touch: z = fusion(v, t) = [v-block (latent_dim), t-block (latent_dim per finger)];
    every finger goes through one shared tactile encoder and the finger latents are
    concatenated in config.fingers order, so the model still knows which finger feels what;
  * Dim.-Match: z = LayerNorm(Linear(fusion(v, t))) of width latent_dim.
Vis.-Cost plans on the v-block, so it needs late concatenation without Dim.-Match: only
there is the v-block of a predicted z the visual latent itself; other combinations are
refused (`check_buildable`) rather than given a silently different meaning.

Callers pass raw observations; per-key dataset statistics live in registered buffers
(`Normaliser`), so a checkpoint's state_dict carries them.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
from torch import Tensor, nn

from cw_client.shared.modalities import DEPTH, FORCE_FIELD, MODALITY_SPECS, POINTS

from .config import ConfigError, ModelConfig
from .encoders import FORCE_CHANNELS, POINT_CHANNELS, tactile_encoder, visual_encoder
from .fusion import DimMatch, build_fusion
from .losses import (
    INVERSE_DYNAMICS_WEIGHT,
    REGULARISER_WEIGHTS,
    SIMILARITY_WEIGHT,
    prediction_loss,
    regulariser_loss,
    similarity_loss,
)

MIN_STD = 1e-8  # a channel whose std is below this is constant in the data: centred, not scaled


def normalisation_shape(key: str) -> tuple[int, ...] | None:
    """Shape of a key's mean/std (per channel, or one scalar for depth); None for images."""
    kind = MODALITY_SPECS[key].kind
    if kind == POINTS:
        return (POINT_CHANNELS,)
    if kind == FORCE_FIELD:
        return (FORCE_CHANNELS,)
    if kind == DEPTH:
        return (1,)
    return None


def normalisation_keys(config: ModelConfig) -> tuple[str, ...]:
    """The observation keys whose statistics a trainer must compute for this model."""
    return tuple(key for key in config.modalities if normalisation_shape(key) is not None)


def compute_normalisation(samples: dict[str, np.ndarray]) -> dict[str, tuple[Tensor, Tensor]]:
    """Per-key (mean, std) from sample arrays shaped (..., *observation shape).

    Statistics pool every leading axis and, for point clouds and force fields, every
    point or taxel, keeping one value per channel; depth gets one scalar.
    """
    stats = {}
    for key, array in samples.items():
        shape = normalisation_shape(key)
        if shape is None:
            raise ValueError(f"{key!r} takes no statistics (images use fixed scaling)")
        spec_shape = MODALITY_SPECS[key].shape
        if tuple(array.shape[-len(spec_shape):]) != spec_shape:
            raise ValueError(f"{key} samples must end in shape {spec_shape}; got {array.shape}")
        values = np.asarray(array).reshape(-1, shape[0])
        mean = values.mean(axis=0, dtype=np.float64)
        std = values.std(axis=0, dtype=np.float64)
        std = np.where(std < MIN_STD, 1.0, std)
        stats[key] = (torch.tensor(mean, dtype=torch.float32), torch.tensor(std, dtype=torch.float32))
    return stats


class Normaliser(nn.Module):
    """Per-key mean/std as buffers (identity until set), applied as (x - mean) / std."""

    def __init__(self, keys: tuple[str, ...]) -> None:
        super().__init__()
        self.keys = keys
        for key in keys:
            shape = normalisation_shape(key)
            if shape is None:  # normalisation_keys() leaves images out: they are scaled, not standardised
                raise ValueError(f"{key!r} has no normalisation statistics")
            self.register_buffer(f"mean_{key}", torch.zeros(shape))
            self.register_buffer(f"std_{key}", torch.ones(shape))

    def set(self, stats: dict[str, tuple[Tensor, Tensor]]) -> None:
        """Replace every key's statistics at once, so a model is never half normalised."""
        if set(stats) != set(self.keys):
            raise ValueError(f"normalisation needs exactly the keys {sorted(self.keys)}; got {sorted(stats)}")
        for key, (mean, std) in stats.items():
            mean, std = torch.as_tensor(mean), torch.as_tensor(std)
            shape = normalisation_shape(key)
            if tuple(mean.shape) != shape or tuple(std.shape) != shape:
                raise ValueError(f"{key} statistics must have shape {shape}")
            if not (torch.isfinite(mean).all() and torch.isfinite(std).all() and (std > 0).all()):
                raise ValueError(f"{key} statistics must be finite with std > 0")
            getattr(self, f"mean_{key}").copy_(mean)
            getattr(self, f"std_{key}").copy_(std)

    def forward(self, key: str, x: Tensor) -> Tensor:
        if key not in self.keys:
            return x
        mean = getattr(self, f"mean_{key}")
        return (x.to(mean.dtype) - mean) / getattr(self, f"std_{key}")


def check_buildable(config: ModelConfig) -> None:
    """Refuse valid-looking configurations this architecture gives no meaning to."""
    if config.predictor_layers != 1:
        raise ConfigError("the predictor is a one-layer GRU (its hidden state is z); predictor_layers must be 1")
    if config.plan_cost == "visual" and config.tactile != "none" and (config.fusion != "concat" or config.dim_match):
        raise ConfigError("Vis.-Cost needs late concatenation without Dim.-Match: only then is the "
                          "visual block of a predicted latent the visual latent")


class WorldModel(nn.Module):
    """JEPA world model: z = encode(obs), z_{t+1} = GRU(a_t, z_t), trained in latent space."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        check_buildable(config)
        self.config = config
        self.normaliser = Normaliser(normalisation_keys(config))
        self.visual_encoder = visual_encoder(config)
        self.tactile_encoder = tactile_encoder(config)
        tactile_dim = config.latent_dim * len(config.tactile_keys)
        self.fusion = build_fusion(config, config.latent_dim, tactile_dim) if tactile_dim else None
        fused_dim = config.latent_dim + tactile_dim
        self.dim_match = DimMatch(fused_dim, config.latent_dim) if config.dim_match and tactile_dim else None
        self._latent_size = config.latent_dim if self.dim_match is not None else fused_dim
        self.predictor = nn.GRUCell(config.action_dim, self._latent_size)
        self.inverse_model = nn.Sequential(
            nn.Linear(2 * self._latent_size, config.idm_hidden), nn.ReLU(),
            nn.Linear(config.idm_hidden, config.idm_hidden), nn.ReLU(),
            nn.Linear(config.idm_hidden, config.action_dim))

    @property
    def latent_size(self) -> int:
        return self._latent_size

    @property
    def planning_size(self) -> int:
        return self.config.latent_dim if self.config.plan_cost == "visual" else self._latent_size

    def set_normalisation(self, stats: dict[str, tuple[Tensor, Tensor]]) -> None:
        """Store dataset statistics (see `compute_normalisation`) in the state_dict buffers."""
        self.normaliser.set(stats)

    def _check_observation(self, obs: dict[str, Tensor]) -> None:
        missing = [key for key in self.config.modalities if key not in obs]
        if missing:
            raise KeyError(f"observation lacks {missing}; this model reads {list(self.config.modalities)}")
        for key in self.config.modalities:
            shape = MODALITY_SPECS[key].shape
            if tuple(obs[key].shape[1:]) != shape:
                raise ValueError(f"{key} must be a batch (B, *{shape}); got {tuple(obs[key].shape)}")

    def encode_branches(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """Pre-fusion latents: visual (B, latent_dim) and tactile (B, latent_dim * fingers) or None."""
        self._check_observation(obs)
        visual_key = self.config.visual
        visual = self.visual_encoder(self.normaliser(visual_key, obs[visual_key]))
        if self.tactile_encoder is None:
            return visual, None
        keys = self.config.tactile_keys
        fingers = torch.cat([self.normaliser(key, obs[key]) for key in keys])  # one encoder pass
        tactile = torch.cat(self.tactile_encoder(fingers).chunk(len(keys)), dim=-1)
        return visual, tactile

    def fuse(self, visual: Tensor, tactile: Tensor | None) -> Tensor:
        """Pre-fusion latents -> z."""
        if tactile is None:
            return visual
        if self.fusion is None:  # a tactile latent comes only from a model with a tactile branch
            raise ValueError("this model has no tactile branch to fuse")
        fused = self.fusion(visual, tactile)
        return fused if self.dim_match is None else self.dim_match(fused)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """Raw observation batch (uint8 images, float32 otherwise) -> z (B, latent_size)."""
        return self.fuse(*self.encode_branches(obs))

    def step(self, z: Tensor, action: Tensor, predictor: nn.Module | None = None) -> Tensor:
        """One predictor step z_{t+1} = GRU(a_t, z_t); actions already in [-1, 1].
        `predictor` swaps in another cell with the same call signature (the planner's
        int8 copy of the GRU); None uses the model's own."""
        cell = self.predictor if predictor is None else predictor
        return cell(action.to(z.dtype), z)

    def rollout(self, z0: Tensor, actions: Tensor, predictor: nn.Module | None = None) -> Tensor:
        """Autoregressive prediction: z0 (B, D), actions (B, H, A) -> latents (B, H, D)."""
        latents, z = [], z0
        for step in range(actions.shape[1]):
            z = self.step(z, actions[:, step], predictor)
            latents.append(z)
        return torch.stack(latents, dim=1)

    def planning_latent(self, z: Tensor) -> Tensor:
        """What the planning cost compares: z, or its visual block under Vis.-Cost."""
        return z[..., :self.config.latent_dim] if self.config.plan_cost == "visual" else z

    def inverse_dynamics(self, z_t: Tensor, z_next: Tensor) -> Tensor:
        """Action estimate (B, A) from consecutive latents."""
        return self.inverse_model(torch.cat([z_t, z_next], dim=-1))

    def losses(self, batch: dict) -> dict[str, Tensor]:
        """Training objective on a batch {"obs": {key: (B, T, ...)}, "action": (B, T-1, A)}.

        Prediction rolls out from the first frame with the recorded actions and compares
        against the encoded later frames (targets not detached: EB-JEPA trains without
        stop-gradient and relies on the regulariser). Regulariser and temporal similarity
        act on the pre-fusion visual latent, or on [visual, tactile] with regularise="both";
        inverse dynamics reads the full z the predictor propagates.
        """
        action = batch["action"]
        batch_size, steps = action.shape[0], action.shape[1] + 1
        if action.shape[-1] != self.config.action_dim:
            raise ValueError(f"actions must have {self.config.action_dim} components; got {tuple(action.shape)}")
        obs = {key: batch["obs"][key] for key in self.config.modalities if key in batch["obs"]}
        for key, value in obs.items():
            if tuple(value.shape[:2]) != (batch_size, steps):
                raise ValueError(f"obs[{key!r}] must start with (B, T) = {(batch_size, steps)}; "
                                 f"got {tuple(value.shape)}")
        visual, tactile = self.encode_branches({key: value.flatten(0, 1) for key, value in obs.items()})
        z = self.fuse(visual, tactile).unflatten(0, (batch_size, steps))
        pre_fusion = visual if tactile is None or self.config.regularise != "both" else torch.cat([visual, tactile], -1)
        regularised = pre_fusion.unflatten(0, (batch_size, steps))
        action = action.to(z.dtype)
        losses = {
            "prediction": prediction_loss(self.rollout(z[:, 0], action), z[:, 1:]),
            "regulariser": regulariser_loss(self.config.regulariser, regularised),
            "similarity": similarity_loss(regularised),
            "inverse_dynamics": (self.inverse_dynamics(z[:, :-1], z[:, 1:]) - action).pow(2).mean(),
        }
        losses["total"] = (losses["prediction"] + REGULARISER_WEIGHTS[self.config.regulariser] * losses["regulariser"]
                           + SIMILARITY_WEIGHT * losses["similarity"]
                           + INVERSE_DYNAMICS_WEIGHT * losses["inverse_dynamics"])
        return losses


def _meta_model(config: ModelConfig) -> WorldModel:
    """The model built on the meta device: shapes without memory or initialisation time."""
    with torch.device("meta"):
        return WorldModel(config)


def parameter_count(config: ModelConfig) -> int:
    """Trainable parameters of the model a config names."""
    return sum(p.numel() for p in _meta_model(config).parameters())


def parameter_table(configs: Iterable[ModelConfig]) -> str:
    """Markdown table of latent size and parameter count per configuration."""
    rows = ["| visual | tactile | fusion | latent | parameters |", "|---|---|---|---:|---:|"]
    for config in configs:
        model = _meta_model(config)
        count = sum(p.numel() for p in model.parameters())
        fusion = config.fusion + (" + Dim.-Match" if config.dim_match else "")
        rows.append(f"| {config.visual} | {config.tactile} | {fusion} | {model.latent_size} | {count / 1e6:.2f}M |")
    return "\n".join(rows)
