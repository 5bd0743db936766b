"""The reference world model: shapes over every paper combination and fusion, raw inputs,
rollout semantics, Vis.-Cost, regularisers, normalisation buffers, seeding, and a tiny
training run that learns real dynamics. Tiny sizes keep the whole file fast on 2 cores."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cw_client.shared.modalities import MODALITY_SPECS, POINTCLOUD, tactile_force_field_key
from cw_server.model.config import FUSIONS, ConfigError, ModelConfig, paper_combinations
from cw_server.model.losses import sigreg_regulariser, vc_regulariser
from cw_server.model.world_model import (
    WorldModel,
    compute_normalisation,
    normalisation_keys,
    parameter_count,
    parameter_table,
)

TINY = dict(latent_dim=32, cnn_widths=(4, 8, 8), image_size=32, pointnet_widths=(8, 16, 32), taxel_dim=8,
            idm_hidden=32)
ACTION_DIM = 6


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: thread start-up costs more than it saves, badly so on a busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny(config: ModelConfig, **changes) -> ModelConfig:
    return dataclasses.replace(config, **{**TINY, **changes})


def tiny_pc_ff(**changes) -> ModelConfig:
    return tiny(ModelConfig(visual=POINTCLOUD, tactile="force_field", action_dim=ACTION_DIM), **changes)


def raw_obs(config: ModelConfig, batch: tuple[int, ...], seed: int = 0) -> dict[str, torch.Tensor]:
    """Random observations in the raw dtypes of cw_client.shared.modalities."""
    generator = torch.Generator().manual_seed(seed)
    obs = {}
    for key in config.modalities:
        spec = MODALITY_SPECS[key]
        shape = batch + spec.shape
        if spec.dtype == np.uint8:
            obs[key] = torch.randint(0, 256, shape, dtype=torch.uint8, generator=generator)
        else:
            obs[key] = torch.rand(shape, generator=generator)
    return obs


def build(config: ModelConfig, seed: int = 0) -> WorldModel:
    torch.manual_seed(seed)
    return WorldModel(config)


@pytest.mark.parametrize("base", paper_combinations(ACTION_DIM), ids=lambda c: f"{c.visual}-{c.tactile}")
def test_shapes_for_every_paper_combination(base: ModelConfig):
    config = tiny(base)
    model = build(config)
    expected = 32 * (1 + len(config.tactile_keys))
    assert model.latent_size == model.planning_size == expected
    with torch.no_grad():
        z = model.encode(raw_obs(config, (2,)))
        assert z.shape == (2, expected) and z.dtype == torch.float32 and torch.isfinite(z).all()
        assert model.rollout(z, torch.zeros(2, 4, ACTION_DIM)).shape == (2, 4, expected)
        assert model.inverse_dynamics(z, z).shape == (2, ACTION_DIM)
        assert model.planning_latent(z).shape == (2, model.planning_size)


@pytest.mark.parametrize("fusion", FUSIONS)
def test_each_fusion_with_two_fingers_trains_end_to_end(fusion: str):
    config = tiny_pc_ff(fusion=fusion, fingers=("right", "left"))
    model = build(config)
    z = model.encode(raw_obs(config, (3,)))
    assert z.shape == (3, 96)
    batch = {"obs": raw_obs(config, (4, 3)), "action": torch.rand(4, 2, ACTION_DIM) * 2 - 1}
    model.losses(batch)["total"].backward()
    touched = [p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in model.tactile_encoder.parameters()]
    assert all(touched)


def test_fingers_are_distinguishable():
    """Concatenation in config.fingers order: swapping the fingers' fields changes z."""
    config = tiny_pc_ff(fingers=("right", "left"))
    model = build(config)
    obs = raw_obs(config, (2,))
    right, left = tactile_force_field_key("right"), tactile_force_field_key("left")
    swapped = {**obs, right: obs[left], left: obs[right]}
    with torch.no_grad():
        z, z_swapped = model.encode(obs), model.encode(swapped)
    assert torch.equal(z[:, :32], z_swapped[:, :32])
    assert torch.allclose(z[:, 32:64], z_swapped[:, 64:]) and not torch.allclose(z, z_swapped)


def test_dim_match_projects_to_latent_dim():
    model = build(tiny_pc_ff(dim_match=True))
    assert model.latent_size == 32
    assert model.encode(raw_obs(model.config, (2,))).shape == (2, 32)


def test_encode_takes_raw_dtypes_and_rejects_bad_input():
    config = tiny(ModelConfig(visual="front", tactile="depth", action_dim=ACTION_DIM))
    model = build(config)
    obs = raw_obs(config, (2,))
    assert obs["front"].dtype == torch.uint8 and obs["tactile_depth_right"].shape == (2, 320, 240)
    with torch.no_grad():
        z = model.encode(obs)
        as_float = model.encode({**obs, "front": obs["front"].float() / 255.0})
    assert torch.allclose(z, as_float, atol=1e-5)  # uint8 is scaled to [0, 1] inside
    with pytest.raises(KeyError):
        model.encode({"front": obs["front"]})
    with pytest.raises(ValueError):
        model.encode({**obs, "front": obs["front"][:, :128]})


def test_rollout_is_repeated_step():
    model = build(tiny_pc_ff())
    z0 = torch.randn(3, model.latent_size)
    actions = torch.rand(3, 5, ACTION_DIM) * 2 - 1
    with torch.no_grad():
        rolled = model.rollout(z0, actions)
        z = z0
        for step in range(5):
            z = model.step(z, actions[:, step])
            assert torch.allclose(rolled[:, step], z)


def test_vis_cost_plans_on_the_visual_latent():
    config = tiny_pc_ff(plan_cost="visual")
    model = build(config)
    assert (model.latent_size, model.planning_size) == (64, 32)
    obs = raw_obs(config, (2,))
    with torch.no_grad():
        visual, _ = model.encode_branches(obs)
        assert torch.equal(model.planning_latent(model.encode(obs)), visual)
        assert model.planning_latent(torch.zeros(7, 6, 64)).shape == (7, 6, 32)
    for refused in (dict(fusion="film"), dict(fusion="cross_attention"), dict(dim_match=True)):
        with pytest.raises(ConfigError):
            WorldModel(tiny_pc_ff(plan_cost="visual", **refused))


def test_losses_terms_and_total():
    config = tiny_pc_ff()
    model = build(config)
    batch = {"obs": raw_obs(config, (8, 3)), "action": torch.rand(8, 2, ACTION_DIM) * 2 - 1}
    losses = model.losses(batch)
    assert {"total", "prediction", "regulariser", "similarity", "inverse_dynamics"} <= set(losses)
    expected = (losses["prediction"] + losses["regulariser"] + 0.1 * losses["similarity"]
                + 0.1 * losses["inverse_dynamics"])
    assert torch.allclose(losses["total"], expected)
    with pytest.raises(ValueError):
        model.losses({**batch, "action": batch["action"][:, :1]})


def test_visual_only_regularisation_leaves_touch_free():
    """Default: regulariser and similarity never reach the tactile encoder; 'both' does."""
    for regularise, reaches in (("visual", False), ("both", True)):
        config = tiny_pc_ff(regularise=regularise)
        model = build(config)
        losses = model.losses({"obs": raw_obs(config, (8, 3)), "action": torch.zeros(8, 2, ACTION_DIM)})
        (losses["regulariser"] + losses["similarity"]).backward()
        grads = [p.grad for p in model.tactile_encoder.parameters()]
        assert any(g is not None and g.abs().sum() > 0 for g in grads) == reaches


def test_vc_regulariser_separates_spread_from_collapse():
    generator = torch.Generator().manual_seed(0)
    spread = torch.randn(1024, 16, generator=generator)
    collapsed = torch.ones(1024, 16) + 1e-3 * torch.randn(1024, 16, generator=generator)
    correlated = torch.randn(1024, 1, generator=generator).expand(1024, 16)
    assert vc_regulariser(spread) < 0.02
    assert vc_regulariser(collapsed) > 0.9
    assert vc_regulariser(correlated) > 0.9  # unit variance but one direction: covariance term


def test_sigreg_separates_gaussian_from_collapse():
    torch.manual_seed(0)
    gaussian = torch.randn(256, 16)
    collapsed = 0.01 * torch.randn(256, 16)
    shifted = torch.randn(256, 16) + 2.0
    wide = 3.0 * torch.randn(256, 16)
    low, *high = (float(sigreg_regulariser(x)) for x in (gaussian, collapsed, shifted, wide))
    assert low < 3.0 and min(high) > 30 * low


def test_sigreg_config_trains():
    config = tiny_pc_ff(regulariser="sigreg")
    model = build(config)
    losses = model.losses({"obs": raw_obs(config, (8, 3)), "action": torch.zeros(8, 2, ACTION_DIM)})
    losses["total"].backward()
    assert torch.isfinite(losses["total"]) and losses["regulariser"] > 0


def test_normalisation_lives_in_the_state_dict():
    config = tiny(ModelConfig(visual=POINTCLOUD, tactile="depth", action_dim=ACTION_DIM, fingers=("right", "left")))
    model = build(config)
    keys = normalisation_keys(config)
    assert keys == ("pointcloud", "tactile_depth_right", "tactile_depth_left")
    rng = np.random.default_rng(0)
    samples = {key: rng.normal(3.0, 2.0, (4,) + MODALITY_SPECS[key].shape).astype(np.float32) for key in keys}
    samples["pointcloud"][..., 5] = 0.5  # a constant channel is centred, not blown up
    stats = compute_normalisation(samples)
    mean, std = stats["pointcloud"]
    assert mean.shape == std.shape == (6,) and stats["tactile_depth_left"][0].shape == (1,)
    assert torch.allclose(mean[:5], torch.full((5,), 3.0), atol=0.05) and std[5] == 1.0
    obs = raw_obs(config, (2,))
    with torch.no_grad():
        before = model.encode(obs)
        model.set_normalisation(stats)
        after = model.encode(obs)
    assert not torch.allclose(before, after)
    state = model.state_dict()
    assert torch.equal(state["normaliser.mean_pointcloud"], mean)
    assert "normaliser.std_tactile_depth_left" in state
    restored = build(config, seed=1)
    restored.load_state_dict(state)
    with torch.no_grad():
        assert torch.equal(restored.encode(obs), after)
    with pytest.raises(ValueError):
        model.set_normalisation({"pointcloud": stats["pointcloud"]})
    with pytest.raises(ValueError):
        compute_normalisation({"front": np.zeros((1, 256, 256, 3), np.uint8)})


def test_same_seed_same_weights():
    config = tiny_pc_ff(fusion="cross_attention")
    first, second, other = build(config, 0).state_dict(), build(config, 0).state_dict(), build(config, 1).state_dict()
    assert all(torch.equal(first[key], second[key]) for key in first)
    assert not all(torch.equal(first[key], other[key]) for key in first)


def test_parameter_counts_match_the_paper_for_point_clouds():
    """Paper: point-cloud models 1.6M-5.4M parameters, image models 14M+."""
    pointcloud = ModelConfig(visual=POINTCLOUD, action_dim=ACTION_DIM)
    assert 1.5e6 < parameter_count(pointcloud) < 1.7e6
    assert 5.2e6 < parameter_count(dataclasses.replace(pointcloud, tactile="force_field")) < 5.6e6
    assert parameter_count(ModelConfig(visual="front", action_dim=ACTION_DIM)) > 14e6
    small = tiny_pc_ff()
    assert parameter_count(small) == sum(p.numel() for p in build(small).parameters())
    assert "| pointcloud | force_field | concat | 1024 |" in parameter_table([dataclasses.replace(pointcloud,
                                                                                            tactile="force_field")])


def translated_clouds(episodes: int, steps: int, generator: torch.Generator) -> dict:
    """A fixed coloured cloud translated by the first three action components, 0.3 per unit."""
    base = torch.rand(1024, 3, generator=torch.Generator().manual_seed(7)) - 0.5
    colour = (base + 0.5).clamp(0, 1)
    actions = torch.rand(episodes, steps - 1, ACTION_DIM, generator=generator) * 2 - 1
    start = torch.rand(episodes, 1, 3, generator=generator) - 0.5
    offsets = torch.cat([start, start + 0.3 * actions[..., :3].cumsum(dim=1)], dim=1)  # (E, T, 3)
    xyz = base + offsets[:, :, None, :]
    cloud = torch.cat([xyz, colour.expand(episodes, steps, -1, -1)], dim=-1)
    return {"obs": {POINTCLOUD: cloud}, "action": actions}


def test_tiny_training_learns_the_dynamics():
    """150 AdamW steps: the held-out prediction loss falls, and the predictor uses the actions
    (with the actions shuffled across episodes it predicts far worse)."""
    torch.manual_seed(0)
    config = tiny(ModelConfig(visual=POINTCLOUD, action_dim=ACTION_DIM), pointnet_widths=(8, 16))
    model = WorldModel(config)
    generator = torch.Generator().manual_seed(0)
    held_out = translated_clouds(32, 3, generator)
    shuffled = {"obs": held_out["obs"], "action": held_out["action"].roll(1, dims=0)}
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-2, weight_decay=1e-4)

    def prediction(batch: dict) -> float:
        with torch.no_grad():
            return float(model.losses(batch)["prediction"])

    first = prediction(held_out)
    for _ in range(150):
        losses = model.losses(translated_clouds(8, 3, generator))
        optimiser.zero_grad()
        losses["total"].backward()
        optimiser.step()
    last, without_actions = prediction(held_out), prediction(shuffled)
    with torch.no_grad():
        z = model.encode({POINTCLOUD: held_out["obs"][POINTCLOUD][:, 0]})
    assert last < 0.3 * first, (first, last)
    assert last < 0.5 * without_actions, (last, without_actions)
    assert z.std(dim=0).mean() > 0.3  # not collapsed: the regulariser holds the spread
