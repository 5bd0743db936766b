"""Numeric precision of the planner's candidate rollouts.

The 4 x 6 GRU steps on a 100 x D batch dominate a CEM plan (measured: about 90 % of a
point-cloud-plus-force-field plan at D = 1024), and they only have to rank candidates,
not reproduce training-time numbers. Three choices, measured in benchmarks/RESULTS.md:

- "float32": the model's own rollout, bit-for-bit what evaluation used before options existed;
- "bfloat16": CPU autocast; about 2x faster on CPUs with AVX512-BF16, slower without;
- "int8": the GRU's weights quantised per tensor to int8 once per planner (PyTorch dynamic
  quantisation: activations are quantised on the fly, accumulation in int32); about 4x
  faster at D = 1024 on 2 threads, 1.3 % relative latent error after 6 steps.

Costs are always summed in float32 on the rollout's output. Importing this module does not
import torch (the server's socket loop and command line read ROLLOUT_PRECISIONS from it).
"""
from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported where it is used, so the names here cost nothing to import
    import torch

ROLLOUT_PRECISIONS = ("float32", "bfloat16", "int8")

Rollout = Callable[["torch.Tensor", "torch.Tensor"], "torch.Tensor"]


def candidate_rollout(model, precision: str) -> Rollout:
    """`rollout(z0 (B, D), actions (B, H, A)) -> (B, H, D)` for `model` at `precision`.

    int8 needs the reference model's interface (a `predictor` GRUCell and a `rollout`
    that accepts a replacement cell); any other model gets a clear ValueError."""
    import torch

    if precision not in ROLLOUT_PRECISIONS:
        raise ValueError(f"rollout precision must be one of {ROLLOUT_PRECISIONS}; got {precision!r}")
    if precision == "float32":
        return model.rollout
    if precision == "bfloat16":
        def rollout(z0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            with torch.autocast(z0.device.type, dtype=torch.bfloat16):
                return model.rollout(z0, actions)
        return rollout
    cell = getattr(model, "predictor", None)
    if not isinstance(cell, torch.nn.GRUCell):
        raise ValueError(f"int8 rollouts need a model whose predictor is a torch.nn.GRUCell; "
                         f"{type(model).__name__} has {type(cell).__name__}")
    quantised = quantised_gru_cell(cell)
    return lambda z0, actions: model.rollout(z0, actions, predictor=quantised)


def quantised_gru_cell(cell: torch.nn.GRUCell) -> torch.nn.Module:
    """A dynamically int8-quantised copy of `cell`; the original is left untouched.

    torch.ao.quantization is marked deprecated in favour of torchao (not a dependency here)
    but ships and works in every torch this project allows; its warning is silenced here."""
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from torch.ao.quantization import quantize_dynamic
        wrapper = torch.nn.Sequential(cell)
        return quantize_dynamic(wrapper, {torch.nn.GRUCell}, dtype=torch.qint8, inplace=False)[0]
