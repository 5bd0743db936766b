"""Simulation-core benchmark: physics rate, per-modality observation cost, and baselines.

Pinned to one core. Prints one table; every figure is measured in this run, including the
baselines it is compared against:
  * physics: control steps/s with no observations, holding a grasp and during insertion
    contact, for the chosen 480 Hz x 48 recipe and the stock 240 Hz x 24 setting, with
    the socket-wall penetration and in-grasp slip each produces;
  * observations: milliseconds per modality (and the combinations the targets name)
    beside bare `getCameraImage` calls for the same cameras.

    python benchmarks/bench_sim.py [--repeats 20]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time

import numpy as np

from cw_client.shared.modalities import (
    ALL_MODALITIES,
    FRONT,
    POINTCLOUD,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
)
from cw_server import make_env
from cw_server.data.experts.insertion import InsertionExpert
from cw_server.sim.cameras import render, wrist_pose
from cw_server.sim.observations import CAMERA, POINTCLOUD_CAMERA, ObservationSuite
from cw_server.sim.physics import PhysicsConfig

STOCK = PhysicsConfig(substeps=24, solver_iterations=50)
CHOSEN = PhysicsConfig()


def _physics(config: PhysicsConfig, episodes: int) -> dict[str, float]:
    """Steps/s holding the grasp and during expert insertions; worst wall penetration, and
    the worst in-grasp slip over the episodes that seated (a jammed plug that the expert
    keeps pushing slips by design: the grasp is friction, not a weld)."""
    env = make_env("insertion_usb", seed=0, physics=config)
    hold_times, insert_times, penetration, slip, seated, jams, tilted = [], [], 0.0, 0.0, 0, 0, 0
    try:
        for episode in range(episodes):
            env.reset(seed=episode)
            world, task = env.world, env.task
            for _ in range(10):
                start = time.perf_counter()
                env.step(np.zeros(6))
                hold_times.append(time.perf_counter() - start)
            expert = InsertionExpert(task)
            expert.reset(world, np.random.default_rng(episode))
            grasp = world.ee_pose()[2] - world.object_pose()[2]
            episode_slip = 0.0
            for _ in range(60):
                action = expert.act(world)
                start = time.perf_counter()
                env.step(action)
                insert_times.append(time.perf_counter() - start)
                contacts = world.client.getContactPoints(world.scene.plug, world.scene.socket)
                if contacts:
                    penetration = max(penetration, -min(c[8] for c in contacts))
                tip = world.object_pose()[2] - task.geometry.tip_size[2] / 2
                episode_slip = max(episode_slip, abs(world.ee_pose()[2] - world.object_pose()[2] - grasp))
                if tip < 0.0005:
                    seated += 1
                    slip = max(slip, episode_slip)
                    break
            misaligned, passed = _push_without_aligning(env, episode)
            jams += int(misaligned and not passed)
            tilted += int(misaligned)
    finally:
        env.close()
    return {"jammed": jams, "tilted": tilted, "hold_steps_per_s": 1 / np.median(hold_times),
            "insert_steps_per_s": 1 / np.median(insert_times),
            "max_penetration_mm": penetration * 1e3, "max_slip_mm": slip * 1e3, "seated": seated,
            "episodes": episodes}


def _push_without_aligning(env, seed: int) -> tuple[bool, bool]:
    """Centre the plug over the hole without undoing its tilt and push straight down.
    Returns (tilt above 4 degrees, tip got past half the socket depth)."""
    env.reset(seed=seed)
    world, task = env.world, env.task
    tilt = np.degrees(2 * np.arccos(min(1.0, abs(world.object_pose()[6]))))
    expert = InsertionExpert(task)
    expert.reset(world, np.random.default_rng(seed))
    for _ in range(40):
        action = expert.act(world)
        action[3:] = 0.0
        socket = world.scene.socket_position()
        action[:2] = np.clip((socket[:2] - world.object_pose()[:2]) / 0.01, -1, 1)
        action[2] = -0.5 if np.linalg.norm(socket[:2] - world.object_pose()[:2]) < 0.002 else 0.0
        env.step(action)
    tip = world.object_pose()[2] - task.geometry.tip_size[2] / 2
    return bool(tilt > 4.0), bool(tip < task.geometry.socket_depth / 2)


def _time(fn, repeats: int) -> float:
    fn()  # warm-up (table loading, caches)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return float(np.median(samples)) * 1e3


def _observations(repeats: int) -> list[tuple[str, float, float | None]]:
    """(name, ms, baseline ms) for each modality set, in a grasp pressed onto the socket."""
    env = make_env("insertion_usb", seed=0)
    env.reset()
    world = env.world
    expert = InsertionExpert(env.task)
    expert.reset(world, np.random.default_rng(0))
    for _ in range(12):  # part-way into the socket: both fingers and the socket in contact
        env.step(expert.act(world))
    client, light = world.client, world.scene.light_color

    def bare(spec, pose, depth):
        return lambda: render(client, spec, pose, with_depth=depth, light_color=light)

    hand = world.robot.link_pose(world.robot.hand_link)
    wrist = wrist_pose(hand[0], np.array(client.getMatrixFromQuaternion(hand[1])).reshape(3, 3))
    front = env.suite.front_pose
    baselines = {
        FRONT: _time(bare(CAMERA, front, False), repeats),
        WRIST: _time(bare(CAMERA, wrist, False), repeats),
        POINTCLOUD: _time(bare(POINTCLOUD_CAMERA, front, True), repeats),
    }
    sets = {
        FRONT: (FRONT,), WRIST: (WRIST,), POINTCLOUD: (POINTCLOUD,),
        "tactile_depth (1 finger)": (tactile_depth_key("right"),),
        "tactile_rgb+depth (1 finger)": (tactile_depth_key("right"), tactile_rgb_key("right")),
        "tactile_force_field (1 finger)": (tactile_force_field_key("right"),),
        "pointcloud+force_field (2 fingers)": (POINTCLOUD, tactile_force_field_key("right"),
                                               tactile_force_field_key("left")),
        "all six (both fingers)": ALL_MODALITIES,
    }
    rows = []
    for name, modalities in sets.items():
        suite = ObservationSuite(modalities, env.task.spec.view)
        rows.append((name, _time(lambda suite=suite: suite.observe(world), repeats), baselines.get(name)))
    rows.append(("bare renders front+wrist+pointcloud camera", sum(baselines.values()), None))
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=12)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    print("physics (insertion_usb, no observations, one core)")
    print(f"{'setting':<28}{'hold steps/s':>14}{'insert steps/s':>16}{'max pen. mm':>13}{'seated slip mm':>16}"
          f"{'aligned seated':>16}{'tilted jammed':>15}")
    for name, config in (("chosen 480 Hz x 48, 50 it", CHOSEN), ("stock 240 Hz x 24, 50 it", STOCK)):
        r = _physics(config, args.episodes)
        print(f"{name:<28}{r['hold_steps_per_s']:>14.0f}{r['insert_steps_per_s']:>16.0f}"
              f"{r['max_penetration_mm']:>13.2f}{r['max_slip_mm']:>16.2f}{r['seated']:>13}/{r['episodes']:<2}"
              f"{r['jammed']:>12}/{r['tilted']:<2}")
    print()
    print("observations (median ms per call, during insertion contact, one core)")
    print(f"{'modalities':<44}{'ms':>8}{'bare getCameraImage ms':>25}")
    for name, ms, baseline in _observations(args.repeats):
        base = f"{baseline:.1f}" if baseline is not None else "-"
        print(f"{name:<44}{ms:>8.1f}{base:>25}")


if __name__ == "__main__":
    main()
