"""PyBullet physics client set up with the contact recipe that keeps tight insertions stable.

The stock setup (240 Hz, soft mesh fingers) lets plugs sink millimetres into socket walls and
slip in the grasp; 480 Hz with 48 substeps per 10 Hz control step, 50 solver iterations and
primitive geometry keeps penetration below a millimetre (benchmarks/RESULTS.md, "physics").
Every setting that affects determinism is made explicit here.
"""
from __future__ import annotations

from dataclasses import dataclass

from pybullet_utils.bullet_client import BulletClient

from cw_server.sim.bullet import direct_client


@dataclass(frozen=True)
class PhysicsConfig:
    """Integration settings; `control_hz * substeps` is the physics rate.

    `finger_gear_force` caps the constraint that couples the two fingers (N). It is kept
    below the 40 N each finger motor pushes with, so the coupling synchronises the fingers
    in free motion and centres a light object, but a finger whose mate is stopped by a
    fixed part (a nut on its bolt) still closes onto it: with the v1 cap (100 N) a 1 mm
    offset of the hand left one pad pushing with both motors' 80 N and the other in the
    air (benchmarks/RESULTS.md, "Screwing grasp v2").
    """

    control_hz: float = 10.0
    substeps: int = 48
    solver_iterations: int = 50
    gravity: float = -9.81
    finger_gear_force: float = 15.0

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def physics_dt(self) -> float:
        return self.control_dt / self.substeps


def connect(config: PhysicsConfig) -> BulletClient:
    """A headless (DIRECT) client configured for deterministic contact simulation."""
    client = direct_client()
    configure(client, config)
    return client


def configure(client: BulletClient, config: PhysicsConfig) -> None:
    """Apply the settings; called again after every resetSimulation."""
    client.setGravity(0.0, 0.0, config.gravity)
    # One stepSimulation call is one physics step; the world calls it `substeps` times per
    # control step. (PyBullet's internal substepping would give the same motion but report
    # contact forces divided by the number of substeps.)
    client.setTimeStep(config.physics_dt)
    client.setPhysicsEngineParameter(
        numSubSteps=0,
        numSolverIterations=config.solver_iterations,
        deterministicOverlappingPairs=1,
        enableFileCaching=0,
    )
