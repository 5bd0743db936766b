"""Where a job's episodes are played: in the job's own process (`local`, the default) or on
a Ray cluster (`ray`, the `cluster` extra). See base.py for the interface."""
from __future__ import annotations

from cw_server.eval.backends.base import Backend

BACKENDS = ("local", "ray")


def make_backend(name: str, address: str | None = None, **options) -> Backend:
    """The backend called `name`; `address` is the Ray cluster's (ray only), `options` go to
    the backend (ray: workers, retries). ValueError for an unknown name."""
    if name == "local":
        if address is not None or options:
            raise ValueError("the local backend takes no address or options")
        from cw_server.eval.backends.local import LocalBackend

        return LocalBackend()
    if name == "ray":
        from cw_server.eval.backends.ray_actors import RayBackend

        return RayBackend(address, **options)
    raise ValueError(f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")
