"""ContactWorld-PyBullet: the simulated tasks and observations, datasets, world models,
planning, evaluation and the evaluation server. `make_env` is the Gymnasium entry point."""
import cw_server.sim.bullet  # noqa: F401 - first: loads pybullet without its banner
from cw_server.env import ContactWorldEnv, make_env
from cw_server.tasks.success import success

__all__ = ["ContactWorldEnv", "make_env", "success"]
