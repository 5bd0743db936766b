"""Live runs and their restores (issue 9, finding 1), per task, measured in this run:

  * mid-contact restore: the state with the firmest grasp of a live expert episode is
    restored into a fresh world and the live run's next actions replayed; object position
    and orientation difference to the live run after 1 and 10 steps, and the largest pad
    force difference over them;
  * out of contact: the same from the episode's first state (open hand), with the number of
    steps that match the live run bit for bit;
  * the alternative that would make both agree exactly, dropping Bullet's contact
    manifolds at every step (a collision-filter reset of every link), against today's
    live run: net shear of the right pad's force field over 10 still steps in a grasp
    (the truth is about 0: nothing moves) and the plug's slip in the hand over 30 steps of
    free carrying (insertion_usb).

    python benchmarks/bench_restore.py [--tasks all]
"""
from __future__ import annotations

import argparse

import numpy as np

from cw_client.shared.modalities import tactile_force_field_key
from cw_server import make_env
from cw_server.data.demonstration import run_expert_episode
from cw_server.sim.frames import to_frame
from cw_server.sim.world import World
from cw_server.tasks.registry import TASKS
from cw_server.tasks.success import pose_errors

STEPS = 10


def _divergence(task_id: str, episode, k: int) -> tuple[float, float, float, float, float, int]:
    env = make_env(task_id)
    try:
        env.reset(options={"state": episode.states[k]})
        rows, exact = [], 0
        for j in range(STEPS):
            env.step(episode.actions[k + j])
            here, live = env.get_state(), episode.states[k + j + 1]
            exact += exact == j and np.array_equal(here.to_vector(), live.to_vector())
            e = pose_errors({"object_pose": here.object_pose, "ee_pose": here.ee_pose},
                            {"object_pose": live.object_pose, "ee_pose": live.ee_pose})
            rows.append((e.object_position * 1e3, e.object_orientation_deg,
                         np.abs(here.pad_forces - live.pad_forces).max()))
        rows = np.array(rows)
        return rows[0, 0], rows[0, 1], rows[-1, 0], rows[-1, 1], rows[:, 2].max(), exact
    finally:
        env.close()


def _drop_manifolds(world: World) -> None:
    """Re-add every collision object (same filters), which destroys its contact manifolds."""
    client = world.client
    for index in range(client.getNumBodies()):
        body = client.getBodyUniqueId(index)
        for link in range(-1, client.getNumJoints(body)):
            static = client.getDynamicsInfo(body, link)[0] == 0.0
            client.setCollisionFilterGroupMask(body, link, 2 if static else 1, -3 if static else -1)


def _grasp_artefacts(drop: bool) -> tuple[float, float]:
    key = tactile_force_field_key("right")
    env = make_env("insertion_usb", modalities=(key,))
    try:
        env.reset(seed=1)
        shear = []
        for _ in range(STEPS):
            if drop:
                _drop_manifolds(env.world)
            obs, *_ = env.step(np.zeros(6))
            shear.append(np.linalg.norm(obs[key][..., 1:].sum(axis=(0, 1))))
        env.reset(seed=1)
        start = env.get_state()
        for _ in range(30):
            if drop:
                _drop_manifolds(env.world)
            env.step(np.array([0.5, 0.3, 0.5, 0.0, 0.0, 0.0]))
        end = env.get_state()
        in_hand = [to_frame(s.ee_pose, s.object_pose[None, :3])[0] for s in (start, end)]
        return float(np.mean(shear)), float(np.linalg.norm(in_hand[1] - in_hand[0]) * 1e3)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="all")
    args = parser.parse_args()
    task_ids = sorted(TASKS) if args.tasks == "all" else args.tasks.split(",")
    print(f"{'task':<28}{'contact: 1 step mm/deg':>24}{f'{STEPS} steps mm/deg':>18}{'pad dN':>8}"
          f"{'free: exact steps':>19}")
    for task_id in task_ids:
        env = make_env(task_id)
        episode = run_expert_episode(env, seed=5, noise=0.1, max_steps=100)
        env.close()
        forces = [s.pad_forces.sum() for s in episode.states[: episode.steps - STEPS]]
        k = int(np.argmax(forces))
        p1, o1, p10, o10, dforce, _ = _divergence(task_id, episode, k)
        *_, exact = _divergence(task_id, episode, 0)
        print(f"{task_id:<28}{p1:>14.2f} / {o1:<7.2f}{p10:>10.2f} / {o10:<6.2f}{dforce:>8.1f}{exact:>12}/{STEPS}")
    for drop in (False, True):
        shear, slip = _grasp_artefacts(drop)
        name = "manifolds dropped every step" if drop else "live (manifolds kept)"
        print(f"{name:<30} still-grasp net shear {shear:6.2f} N   free-carry slip in hand {slip:5.2f} mm")


if __name__ == "__main__":
    main()
