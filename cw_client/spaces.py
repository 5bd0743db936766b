"""Box and Dict spaces in Gymnasium's shape, built from a task spec, without gymnasium.

The thin client imports only numpy, pyzmq and msgpack, so `RemoteEnv` cannot hand out
`gymnasium.spaces` objects (an optional import would make its type depend on what else is
installed, and a RemoteEnv is not a `gymnasium.Env` subclass anyway). These carry what
policies and wrappers read from a space: `shape`, `dtype`, `low`, `high`, `contains` and
`sample`, with Gymnasium's meaning (unbounded entries are +-inf; `sample` draws uniformly
inside finite bounds and from a standard normal where unbounded). Where gymnasium is
installed, `gymnasium.spaces.Box(space.low, space.high, space.shape, space.dtype)` converts.
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from cw_client.replies import ArraySpec


class Box:
    """An array space: every entry in [low, high] (+-inf where unbounded)."""

    def __init__(self, low: Any, high: Any, shape: tuple[int, ...], dtype: Any, seed: int | None = None) -> None:
        self.shape = tuple(int(n) for n in shape)
        self.dtype = np.dtype(dtype)
        self.low = np.broadcast_to(np.asarray(low, dtype=np.float64), self.shape).astype(self.dtype)
        self.high = np.broadcast_to(np.asarray(high, dtype=np.float64), self.shape).astype(self.dtype)
        self.np_random = np.random.default_rng(seed)

    @classmethod
    def from_spec(cls, spec: ArraySpec) -> Box:
        """A Box from the wire's {shape, dtype, low, high} (nil bounds: unbounded)."""
        low = -np.inf if spec["low"] is None else spec["low"]
        high = np.inf if spec["high"] is None else spec["high"]
        return cls(low, high, tuple(spec["shape"]), spec["dtype"])

    def seed(self, seed: int | None = None) -> None:
        self.np_random = np.random.default_rng(seed)

    def contains(self, x: Any) -> bool:
        value = np.asarray(x)
        return (value.shape == self.shape and np.can_cast(value.dtype, self.dtype, "same_kind")
                and bool(np.all(value >= self.low)) and bool(np.all(value <= self.high)))

    def __contains__(self, x: Any) -> bool:
        return self.contains(x)

    def sample(self) -> np.ndarray:
        low, high = self.low.astype(np.float64), self.high.astype(np.float64)
        bounded = np.isfinite(low) & np.isfinite(high)
        draw = self.np_random.standard_normal(self.shape)
        uniform = self.np_random.uniform(np.where(bounded, low, 0.0), np.where(bounded, high, 1.0))
        draw = np.where(bounded, uniform, draw)
        if np.issubdtype(self.dtype, np.integer):
            draw = np.floor(draw + np.where(bounded, 0.5, 0.0))
        return np.clip(draw, low, high).astype(self.dtype)

    def __repr__(self) -> str:
        return f"Box({self.low.min()}, {self.high.max()}, {self.shape}, {self.dtype})"


class Dict(Mapping[str, Box]):
    """Named Boxes, as `gymnasium.spaces.Dict`: an observation is a dict of arrays."""

    def __init__(self, spaces: dict[str, Box]) -> None:
        self.spaces = dict(spaces)

    @classmethod
    def from_spec(cls, spec: Mapping[str, ArraySpec]) -> Dict:
        return cls({key: Box.from_spec(entry) for key, entry in spec.items()})

    def __getitem__(self, key: str) -> Box:
        return self.spaces[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.spaces)

    def __len__(self) -> int:
        return len(self.spaces)

    def seed(self, seed: int | None = None) -> None:
        for index, space in enumerate(self.spaces.values()):
            space.seed(None if seed is None else seed + index)

    def contains(self, x: Any) -> bool:
        return (isinstance(x, Mapping) and set(x) == set(self.spaces)
                and all(space.contains(x[key]) for key, space in self.spaces.items()))

    def sample(self) -> dict[str, np.ndarray]:
        return {key: space.sample() for key, space in self.spaces.items()}

    def __repr__(self) -> str:
        return f"Dict({self.spaces!r})"
