"""ContactWorld-PyBullet simulation server: tasks, observations and (later) evaluation."""
import cw_server.sim.bullet  # noqa: F401 - first: loads pybullet without its banner
from cw_server.env import ContactWorldEnv, make_env
from cw_server.tasks.success import success

__all__ = ["ContactWorldEnv", "make_env", "success"]
