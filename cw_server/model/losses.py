"""Training objectives of the latent world model, as pure functions of tensors.

Anti-collapse regularisers take one group of samples (N, D): the world model applies them
per time step over the batch and averages (the EB-JEPA / LeWorldModel convention), so a
latent that merely drifts over time is not mistaken for spread across samples.
"""
from __future__ import annotations

import torch
from torch import Tensor

VARIANCE_EPS = 1e-4  # inside the sqrt of the variance hinge (VICReg)
STD_TARGET = 1.0  # the hinge asks every feature for at least this standard deviation
SIGREG_PROJECTIONS = 256  # random directions per call
SIGREG_KNOTS = 17  # quadrature points on [0, SIGREG_T_MAX]
SIGREG_T_MAX = 3.0

# Weights of the total objective. Paper: unit variance/covariance weights and
# lambda_sim = lambda_idm = 0.1. SIGReg takes LeWorldModel's lambda = 0.1, because its
# statistic is scaled by the batch size and would otherwise dominate.
REGULARISER_WEIGHTS = {"vc": 1.0, "sigreg": 0.1}
SIMILARITY_WEIGHT = 0.1
INVERSE_DYNAMICS_WEIGHT = 0.1


def variance_term(x: Tensor) -> Tensor:
    """mean_d relu(1 - sqrt(var_d + eps)): zero once every feature spreads with std >= 1."""
    std = torch.sqrt(x.var(dim=0) + VARIANCE_EPS)
    return torch.relu(STD_TARGET - std).mean()


def covariance_term(x: Tensor) -> Tensor:
    """Mean squared off-diagonal covariance: zero for decorrelated features."""
    n, d = x.shape
    centred = x - x.mean(dim=0, keepdim=True)
    cov = centred.T @ centred / (n - 1)
    off_diagonal = cov - torch.diag(torch.diagonal(cov))
    return off_diagonal.pow(2).sum() / (d * (d - 1))


def vc_regulariser(x: Tensor) -> Tensor:
    """VICReg variance + covariance with unit weights (paper), for x of shape (N, D)."""
    return variance_term(x) + covariance_term(x)


def sigreg_regulariser(x: Tensor, projections: int = SIGREG_PROJECTIONS) -> Tensor:
    """SIGReg (LeJEPA / LeWorldModel): Epps-Pulley test of N(0, 1) along random directions.

    Projects x (N, D) onto `projections` random unit directions (drawn from the global
    torch generator, so seeding makes it repeatable) and compares each projection's
    empirical characteristic function with exp(-t^2/2) on a Gaussian-weighted trapezoid
    grid over [0, t_max]. The statistic is scaled by N, as in LeWorldModel, so its size
    does not shrink with the batch. Zero in expectation only for an isotropic Gaussian.
    """
    n, d = x.shape
    directions = torch.randn(d, projections, device=x.device, dtype=x.dtype)
    directions = directions / directions.norm(dim=0, keepdim=True)
    t = torch.linspace(0.0, SIGREG_T_MAX, SIGREG_KNOTS, device=x.device, dtype=x.dtype)
    target = torch.exp(-0.5 * t.square())
    weights = torch.full_like(t, 2 * SIGREG_T_MAX / (SIGREG_KNOTS - 1))
    weights[0] = weights[-1] = SIGREG_T_MAX / (SIGREG_KNOTS - 1)
    phase = (x @ directions).unsqueeze(-1) * t  # (N, projections, knots)
    error = (phase.cos().mean(0) - target).square() + phase.sin().mean(0).square()
    return (error @ (weights * target)).mean() * n


def prediction_loss(predicted: Tensor, encoded: Tensor) -> Tensor:
    """MSE between rolled-out and encoded future latents (targets not detached, as EB-JEPA)."""
    return (predicted - encoded).pow(2).mean()


def similarity_loss(latents: Tensor) -> Tensor:
    """Temporal similarity ||z_{t+1} - z_t||^2, mean over elements; latents (B, T, D)."""
    return (latents[:, 1:] - latents[:, :-1]).pow(2).mean()



REGULARISER_FUNCTIONS = {"vc": vc_regulariser, "sigreg": sigreg_regulariser}


def regulariser_loss(name: str, latents: Tensor) -> Tensor:
    """The named regulariser on each time step's batch of latents (B, T, D), averaged over T."""
    regulariser = REGULARISER_FUNCTIONS[name]
    return torch.stack([regulariser(latents[:, step]) for step in range(latents.shape[1])]).mean()
