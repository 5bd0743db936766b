"""The reference world model's configuration: one frozen, validated record.

A checkpoint's `config.json` is this record plus provenance; the server builds the
architecture it names, so a submission carries numbers, never code. Every one of the
paper's 12 modality combinations is {wrist, front, pointcloud} x {none, tactile depth,
tactile RGB, tactile force field}; the controlled variants of its section "Controlled
Validation" are options here.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

from cw_client.shared.modalities import FINGERS, FRONT, POINTCLOUD, RIGHT, WRIST, tactile_key
from cw_client.shared.modalities import TACTILE_KINDS as SENSED
from cw_server.model.action_range import ActionRangeError, parse_action_range

ARCHITECTURE = "contactworld-jepa-gru"
CONFIG_VERSION = 1

VISUAL_MODALITIES = (WRIST, FRONT, POINTCLOUD)
TACTILE_KINDS = ("none", *SENSED)  # "none", or what the tactile encoder reads: depth, rgb, force_field
FUSIONS = ("concat", "cross_attention", "gating", "film")
REGULARISERS = ("vc", "sigreg")
REGULARISED = ("visual", "both")
PLAN_COSTS = ("fused", "visual")


class ConfigError(ValueError):
    """A configuration that names no buildable model."""


@dataclass(frozen=True)
class ModelConfig:
    visual: str  # wrist | front | pointcloud
    action_dim: int  # 6 (insertion) or 7
    tactile: str = "none"  # none | depth | rgb | force_field
    fingers: tuple[str, ...] = (RIGHT,)  # tactile sensors used (paper: the right finger)
    latent_dim: int = 512  # visual latent (and image tactile latents)
    taxel_dim: int = 64  # force field: per-taxel MLP width before aggregation
    fusion: str = "concat"  # concat (paper default) | cross_attention | gating | film
    dim_match: bool = False  # Dim.-Match: project the fused latent back to latent_dim
    regulariser: str = "vc"  # vc (variance-covariance, paper default) | sigreg
    regularise: str = "visual"  # visual (paper default) | both
    plan_cost: str = "fused"  # fused | visual (Vis.-Cost: plan on the visual latent only)
    cnn_widths: tuple[int, ...] = (16, 32, 32)  # IMPALA stacks
    pointnet_widths: tuple[int, ...] = (64, 128, 256, 512)
    image_size: int = 256  # images are resized to this square before the CNN (paper: 256)
    predictor_layers: int = 1
    idm_hidden: int = 256
    # Per action dimension, the largest magnitude CEM samples (cw_server.model.action_range:
    # `cw-server train` writes its demonstrations' range); None: the whole [-1, 1].
    action_range: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "action_range", parse_action_range(self.action_range, self.action_dim))
        except ActionRangeError as error:
            raise ConfigError(str(error)) from None
        checks = [
            (self.visual in VISUAL_MODALITIES, f"visual must be one of {VISUAL_MODALITIES}"),
            (self.tactile in TACTILE_KINDS, f"tactile must be one of {tuple(TACTILE_KINDS)}"),
            (self.fusion in FUSIONS, f"fusion must be one of {FUSIONS}"),
            (self.regulariser in REGULARISERS, f"regulariser must be one of {REGULARISERS}"),
            (self.regularise in REGULARISED, f"regularise must be one of {REGULARISED}"),
            (self.plan_cost in PLAN_COSTS, f"plan_cost must be one of {PLAN_COSTS}"),
            (self.action_dim in (6, 7), "action_dim must be 6 or 7"),
            (all(f in FINGERS for f in self.fingers) and len(set(self.fingers)) == len(self.fingers)
             and len(self.fingers) >= 1, f"fingers must be a non-empty subset of {FINGERS}"),
            (self.latent_dim >= 8 and self.taxel_dim >= 4, "latent sizes too small"),
            (8 <= self.image_size <= 512, "image_size must lie in [8, 512]"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"{message}; got {self}")

    @property
    def tactile_keys(self) -> tuple[str, ...]:
        return () if self.tactile == "none" else tuple(tactile_key(self.tactile, finger) for finger in self.fingers)

    @property
    def modalities(self) -> tuple[str, ...]:
        """Observation keys the model consumes, visual first."""
        return (self.visual,) + self.tactile_keys

    def to_dict(self) -> dict:
        return {"architecture": ARCHITECTURE, "config_version": CONFIG_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        """Strict: unknown architecture or version, unknown or missing fields are refused."""
        if not isinstance(data, dict):
            raise ConfigError("model config must be a JSON object")
        data = dict(data)
        if data.pop("architecture", None) != ARCHITECTURE:
            raise ConfigError(f"unknown architecture; this server builds {ARCHITECTURE!r}")
        if data.pop("config_version", None) != CONFIG_VERSION:
            raise ConfigError(f"unsupported config_version; this server reads version {CONFIG_VERSION}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown model config fields {unknown}")
        for name in ("fingers", "cnn_widths", "pointnet_widths"):
            if name in data:
                if not isinstance(data[name], list):
                    raise ConfigError(f"{name} must be a list")
                data[name] = tuple(data[name])
        try:
            return cls(**data)
        except TypeError as error:
            raise ConfigError(f"bad model config: {error}") from None

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def paper_combinations(action_dim: int) -> list[ModelConfig]:
    """The paper's 12 modality combinations with default settings."""
    return [ModelConfig(visual=v, tactile=t, action_dim=action_dim) for v in VISUAL_MODALITIES for t in TACTILE_KINDS]
