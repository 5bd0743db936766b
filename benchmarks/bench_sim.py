"""Simulation-core benchmark: physics rate, per-modality observation cost, and baselines.

Pinned to one core. Prints one table; every figure is measured in this run, including the
baselines it is compared against:
  * physics: control steps/s with no observations, holding a grasp and during insertion
    contact, for the chosen 480 Hz x 48 recipe and the stock 240 Hz x 24 setting, with
    the socket-wall penetration and in-grasp slip each produces;
  * observations: milliseconds per modality (and the combinations the targets name)
    beside bare `getCameraImage` calls for the same cameras;
  * steps (issue 21): the cost per control step beyond physics of the point cloud + force
    field and of all six observations along an expert episode of disassembly_barbed_spike,
    beside, at the same states, the bare renders the six need (front, wrist and the full
    point-cloud render) and the point-cloud path as it was before issue 21 (kept here
    only, as `_v4_pointcloud`; it must give the same cloud, and the run checks it does).

    python benchmarks/bench_sim.py [--repeats 20] [--only physics observations steps]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time
from functools import partial

import numpy as np
import open3d

from cw_client.shared.modalities import (
    ALL_MODALITIES,
    DEFAULT_MODALITIES,
    FRONT,
    POINTCLOUD,
    POINTCLOUD_SIZE,
    WRIST,
    tactile_depth_key,
    tactile_force_field_key,
    tactile_rgb_key,
)
from cw_server import make_env
from cw_server.data.experts.insertion import InsertionExpert
from cw_server.data.experts.registry import make_expert
from cw_server.sim.cameras import CameraImage, CameraSpec, render, wrist_pose
from cw_server.sim.observations import CAMERA, POINTCLOUD_CAMERA, ObservationSuite
from cw_server.sim.physics import PhysicsConfig
from cw_server.sim.pointcloud import FPS_CANDIDATES

STOCK = PhysicsConfig(substeps=24, solver_iterations=50)
SECTIONS = ("physics", "observations", "steps")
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
    hidden = env.suite.pointcloud_scenery(world)
    rows.append(("pointcloud camera render, scenery left out", _time(
        lambda: render(client, POINTCLOUD_CAMERA, front, with_depth=True, light_color=light, hidden=hidden), repeats),
        baselines[POINTCLOUD]))
    rows.append(("pointcloud, v4 path before issue 21", _time(lambda: _v4_pointcloud(world, env.suite), repeats),
                 baselines[POINTCLOUD]))
    rows.append(("bare renders front+wrist+pointcloud camera", sum(baselines.values()), None))
    env.close()
    return rows


def _v4_back_project(image: CameraImage, spec: CameraSpec) -> np.ndarray:
    rows, cols = np.mgrid[0 : spec.height, 0 : spec.width]
    ndc_x = (2.0 * (cols + 0.5) / spec.width - 1.0).ravel()
    ndc_y = (1.0 - 2.0 * (rows + 0.5) / spec.height).ravel()
    depth = image.depth.ravel().astype(np.float64)
    tan_half = np.tan(np.deg2rad(spec.fov_deg) / 2.0)
    aspect = spec.width / spec.height
    camera = np.stack([ndc_x * depth * tan_half * aspect, ndc_y * depth * tan_half, -depth, np.ones_like(depth)])
    return (np.linalg.inv(image.view.reshape(4, 4).T) @ camera)[:3].T


def _v4_pointcloud(world, suite: ObservationSuite) -> np.ndarray:
    """The point cloud as benchmark v4 computed it before issue 21 (the baseline, kept here
    only): the whole scene rendered, the image back-projected twice, and the sampled points
    found again in the candidates by a row search."""
    spec, workspace = POINTCLOUD_CAMERA, suite.workspace
    image = render(world.client, spec, suite.front_pose, with_depth=True, light_color=world.scene.light_color)
    xyz = _v4_back_project(image, spec)
    pixels = np.flatnonzero(workspace.contains(xyz) & (image.depth.ravel() < spec.far * 0.999))
    if len(pixels) == 0:
        return np.zeros((POINTCLOUD_SIZE, 6), dtype=np.float32)
    pixels = pixels[::max(1, int(np.ceil(len(pixels) / FPS_CANDIDATES)))]
    if len(pixels) <= POINTCLOUD_SIZE:
        pixels = pixels[np.arange(POINTCLOUD_SIZE) % len(pixels)]
    else:
        candidates = np.ascontiguousarray(xyz[pixels])
        picked = np.asarray(open3d.geometry.PointCloud(open3d.utility.Vector3dVector(candidates))
                            .farthest_point_down_sample(POINTCLOUD_SIZE, 0).points)
        void = np.dtype((np.void, candidates.dtype.itemsize * 3))
        keys, wanted = candidates.view(void).ravel(), np.ascontiguousarray(picked).view(void).ravel()
        order = np.argsort(keys)
        pixels = pixels[order[np.searchsorted(keys[order], wanted)]]
    xyz = _v4_back_project(image, spec)[pixels]
    rgb = image.rgb.reshape(-1, 3)[pixels].astype(np.float64) / 255.0
    return np.concatenate([xyz, rgb], axis=1).astype(np.float32)


def _clock(fn) -> tuple[tuple[float, float], object]:
    """((wall ms, CPU ms of this process), fn's result): on a loaded machine the CPU time
    leaves out the time the process waited for a core."""
    start, cpu = time.perf_counter(), time.process_time()
    result = fn()
    return ((time.perf_counter() - start) * 1e3, (time.process_time() - cpu) * 1e3), result


def _observation_calls(pcff, every) -> dict[str, tuple[float, float]]:
    """(wall, CPU) ms of each observation call and baseline at the current state (see
    `_step_costs`); "mismatch" is 1 when the v4 path's cloud differs from today's."""
    times = {"pcff_obs": _clock(partial(pcff.suite.observe, pcff.world))[0]}
    sensor = pcff.suite._sensor(pcff.world, "right")

    def v4_pcff():
        return _v4_pointcloud(pcff.world, pcff.suite), sensor.force_field(sensor.read_contact())

    times["pcff_v4"], (cloud, _) = _clock(v4_pcff)
    times["mismatch"] = (float(not np.array_equal(cloud, pcff.suite.observe(pcff.world)[POINTCLOUD])),) * 2
    world = every.world
    times["all_obs"] = _clock(partial(every.suite.observe, world))[0]
    client, light, front = world.client, world.scene.light_color, every.suite.front_pose
    hand = world.robot.link_pose(world.robot.hand_link)
    wrist = wrist_pose(hand[0], np.array(client.getMatrixFromQuaternion(hand[1])).reshape(3, 3))

    def renders(hidden):
        render(client, CAMERA, front, with_depth=False, light_color=light)
        render(client, CAMERA, wrist, with_depth=False, light_color=light)
        render(client, POINTCLOUD_CAMERA, front, with_depth=True, light_color=light, hidden=hidden)

    times["bare"] = _clock(partial(renders, ()))[0]
    times["made"] = _clock(partial(renders, every.suite.pointcloud_scenery(world)))[0]
    return times


def _step_costs(task_id: str, max_steps: int) -> dict[str, float]:
    """Median ms per control step along the task's expert episode (seed 0).

    Three environments take the same actions from the same seed (an observation never
    changes the physics, which the run checks at the end): none observed, the point cloud
    + right force field (`DEFAULT_MODALITIES`), all six. "Beyond physics" is a step's
    median less that of the unobserved environment. At every state the observation calls
    are also timed on their own, with the baselines: the bare renders the six need (front
    and wrist RGB and the full 192 x 192 RGB-D point-cloud render), the renders made
    (the point-cloud one without the scenery), and the v4 point-cloud path of before
    issue 21 plus today's force field. The order of the three steps rotates each step, so
    that a load spike does not always land on one of them."""
    names = ("none", "pcff", "all")
    envs = {"none": make_env(task_id, seed=0), "pcff": make_env(task_id, DEFAULT_MODALITIES, seed=0),
            "all": make_env(task_id, ALL_MODALITIES, seed=0)}
    for env in envs.values():
        env.reset()
    expert = make_expert(envs["none"].task)
    expert.reset(envs["none"].world, np.random.default_rng(0))
    samples: dict[str, list[tuple[float, float]]] = {key: [] for key in (
        *names, "pcff_obs", "pcff_v4", "mismatch", "all_obs", "bare", "made")}
    for t in range(max_steps):
        action = np.asarray(expert.act(envs["none"].world), dtype=np.float32)
        done = False
        for name in names[t % 3:] + names[: t % 3]:
            ms, result = _clock(partial(envs[name].step, action))
            samples[name].append(ms)
            done |= bool(result[2] or result[3])
        for key, ms in _observation_calls(envs["pcff"], envs["all"]).items():
            samples[key].append(ms)
        if done:
            break
    vectors = [env.get_state().to_vector() for env in envs.values()]
    same_physics = all(np.array_equal(vectors[0], v) for v in vectors[1:])
    for env in envs.values():
        env.close()
    result = {key: np.median(values, axis=0) for key, values in samples.items()}  # (wall, CPU)
    result.update(steps=len(samples["none"]), same_physics=same_physics,
                  cloud_mismatches=int(sum(m for m, _ in samples["mismatch"])))
    return result


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _print_steps(task_id: str, max_steps: int) -> None:
    load = _load()
    r = _step_costs(task_id, max_steps)
    print(f"observation cost per control step (issue 21): {task_id}, expert episode (seed 0), {r['steps']} steps,"
          f" one core, median ms; load average {load} before, {_load()} after")
    print(f"  same physics in the three environments: {r['same_physics']};"
          f" v4 clouds differing from today's: {r['cloud_mismatches']}")
    print(f"{'':<58}{'wall ms':>9}{'CPU ms':>8}   baseline at the same states: wall (CPU) ms, ratio wall (CPU)")
    beyond_pcff, beyond_all = r["pcff"] - r["none"], r["all"] - r["none"]

    def versus(ms, name, base):
        return (f"{name} {base[0]:.1f} ({base[1]:.1f}): {ms[0] / base[0]:.2f}x ({ms[1] / base[1]:.2f}x)")

    rows = [
        ("physics alone (step, no observations)", r["none"], ""),
        ("point cloud + force field: step beyond physics", beyond_pcff, "target <= 15"),
        ("point cloud + force field: observation call", r["pcff_obs"],
         versus(r["pcff_obs"], "v4 path (full render, v4 sampling)", r["pcff_v4"])),
        ("all six: step beyond physics", beyond_all, ""),
        ("all six: observation call", r["all_obs"],
         versus(r["all_obs"], "bare renders", r["bare"]) + " (target <= 1.15)"),
        ("all six: beyond the renders it makes", r["all_obs"] - r["made"],
         versus(r["all_obs"], "renders made", r["made"])),
    ]
    for name, ms, note in rows:
        print(f"  {name:<56}{ms[0]:>9.1f}{ms[1]:>8.1f}   {note}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                        help="which sections to run (default: all)")
    parser.add_argument("--steps-task", default="disassembly_barbed_spike")
    parser.add_argument("--max-steps", type=int, default=100, help="of the expert episode in the steps section")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    if "physics" in args.only:
        print("physics (insertion_usb, no observations, one core)")
        print(f"{'setting':<28}{'hold steps/s':>14}{'insert steps/s':>16}{'max pen. mm':>13}{'seated slip mm':>16}"
              f"{'aligned seated':>16}{'tilted jammed':>15}")
        for name, config in (("chosen 480 Hz x 48, 50 it", CHOSEN), ("stock 240 Hz x 24, 50 it", STOCK)):
            r = _physics(config, args.episodes)
            print(f"{name:<28}{r['hold_steps_per_s']:>14.0f}{r['insert_steps_per_s']:>16.0f}"
                  f"{r['max_penetration_mm']:>13.2f}{r['max_slip_mm']:>16.2f}{r['seated']:>13}/{r['episodes']:<2}"
                  f"{r['jammed']:>12}/{r['tilted']:<2}")
        print()
    if "observations" in args.only:
        load = _load()
        print(f"observations (median ms per call, during insertion contact, one core; load average {load})")
        print(f"{'modalities':<44}{'ms':>8}{'bare getCameraImage ms':>25}")
        rows = _observations(args.repeats)
        for name, ms, baseline in rows:
            base = f"{baseline:.1f}" if baseline is not None else "-"
            print(f"{name:<44}{ms:>8.1f}{base:>25}")
        table = {name: ms for name, ms, _ in rows}
        ratio = table["all six (both fingers)"] / table["bare renders front+wrist+pointcloud camera"]
        print(f"all six / bare renders: {ratio:.2f}x (target <= 1.15); load average after {_load()}")
        print()
    if "steps" in args.only:
        _print_steps(args.steps_task, args.max_steps)


if __name__ == "__main__":
    main()
