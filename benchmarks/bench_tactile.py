"""Tactile shear v4 against the solver's friction and against weight (issue 20, item 3).

Per task, the expert's grasp (seed 0, first step with >= 5 N on both pads), then
  * static: 6 still control steps;
  * sliding: the object pinned where it is (fixed constraint) and the hand pulled 1 cm up
    in one control step, so the gels slide over it;
and per pad after the last step of each:
  * v4 (`cw_server.sim.tactile.force_field`): the field's total shear against the solver's
    friction on the pad projected on the sensor plane: |total| / |solver| and the cosine;
  * v3, TacSL's k_t |v_t| law capped at mu f_n (`tacsl_shear`), the same two figures: the
    baseline the issue's audit measured;
  * last substep vs mean: |F_last - F_mean| / |F_mean| of the solver's pad friction, F_mean
    sampled after every one of the control step's substeps (a hook before each substep
    reads the previous one's contacts).
Objects that hang free after a 3 cm lift (insertion_usb, exploration_sorting_normal) also
give the weight test: |sum of both pads' shear in the world + m g z| / (m g), from the last
substep and from the substep mean.

    python benchmarks/bench_tactile.py [--tasks insertion_usb,...]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import time

import numpy as np

from cw_client.shared.modalities import FINGERS, tactile_force_field_key
from cw_server import make_env
from cw_server.data.demonstration import expert_until_gripped
from cw_server.sim.frames import frame_pose, rotation_matrix
from cw_server.sim.tactile.force_field import tacsl_shear
from cw_server.sim.tactile.sensor import TactileSensor

DEFAULT_TASKS = "insertion_usb,insertion_power,disassembly_barbed_spike,screwing_nut,exploration_sorting_normal"
FREE = ("insertion_usb", "exploration_sorting_normal")
FIELDS = tuple(tactile_force_field_key(finger) for finger in FINGERS)
GRIP = 5.0


class SubstepSampler:
    """The solver's pad frictions after every substep of the next control step."""

    def __init__(self, world) -> None:
        self.world, self.samples = world, []
        inner = world.scene.before_substep

        def before_substep() -> None:
            world._measure_pad_forces()  # reads the previous substep's contacts
            self.samples.append(world.pad_frictions.copy())
            inner()

        world.scene.before_substep = before_substep

    def step(self, env, action):
        self.samples = []
        obs, *_ = env.step(action)
        return obs, np.mean(self.samples[1:] + [self.world.pad_frictions], axis=0)  # (2, 3)


def _actions(env) -> tuple[np.ndarray, np.ndarray]:
    still = np.zeros(env.action_space.shape, dtype=np.float32)
    still[6:] = env.world.controller.gripper_command
    up = still.copy()
    up[2] = 1.0
    return still, up


def _grasp(task_id: str):
    env = make_env(task_id, modalities=FIELDS, seed=0)
    env.reset()
    expert_until_gripped(env, GRIP)
    return env


def _pad_rows(env, obs, mean: np.ndarray) -> list[dict]:
    rows, world = [], env.world
    for k, (finger, key) in enumerate(zip(FINGERS, FIELDS, strict=True)):
        rotation = rotation_matrix(frame_pose(world.client, world.robot.body, world.robot.fingers[finger].gel_camera))
        solver = world.pad_frictions[k] @ rotation[:, :2]
        field = obs[key].astype(float)
        sensor = TactileSensor(world, finger)
        v3 = (tacsl_shear(sensor.kinematics(sensor.read_contact()), field[..., 0]) @ rotation[:, :2]).sum(axis=(0, 1))
        v4 = field[..., 1:].sum(axis=(0, 1))
        last, avg = world.pad_frictions[k], mean[k]
        rows.append(dict(solver=float(np.linalg.norm(solver)), v4=_compare(v4, solver), v3=_compare(v3, solver),
                         last_vs_mean=float(np.linalg.norm(last - avg) / max(np.linalg.norm(avg), 1e-9))))
    return rows


def _compare(total: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    norm = np.linalg.norm(total) * np.linalg.norm(truth)
    return float(np.linalg.norm(total) / np.linalg.norm(truth)), float(total @ truth / norm) if norm > 0 else 0.0


def _weight_error(env, obs, frictions: np.ndarray) -> tuple[float, float]:
    world = env.world
    body, link = env.scene.object_body, env.scene.object_link
    weight = world.client.getDynamicsInfo(body, link)[0] * 9.81
    field = np.zeros(3)
    for finger, key in zip(FINGERS, FIELDS, strict=True):
        rotation = rotation_matrix(frame_pose(world.client, world.robot.body, world.robot.fingers[finger].gel_camera))
        field += rotation[:, :2] @ obs[key][..., 1:].astype(float).sum(axis=(0, 1))
    down = np.array([0.0, 0.0, -weight])
    solver_mean = frictions.sum(axis=0)
    return float(np.linalg.norm(field - down) / weight), float(np.linalg.norm(solver_mean - down) / weight)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    args = parser.parse_args()
    print("| task | case | pad | solver friction N | v4 total / solver | v4 cosine | v3 total / solver | v3 cosine "
          "| last vs mean substep |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    weights, cost = [], []
    for task_id in args.tasks.split(","):
        for case in ("static", "sliding"):
            env = _grasp(task_id)
            try:
                sampler = SubstepSampler(env.world)
                still, up = _actions(env)
                if case == "static":
                    for _ in range(6):
                        obs, mean = sampler.step(env, still)
                else:
                    client, body, link = env.world.client, env.scene.object_body, env.scene.object_link
                    pose = frame_pose(client, body, link)
                    pin = client.createConstraint(body, link, -1, -1, client.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
                                                  pose[:3].tolist(), childFrameOrientation=pose[3:].tolist())
                    client.changeConstraint(pin, maxForce=1000)
                    obs, mean = sampler.step(env, up)
                for finger, row in zip(FINGERS, _pad_rows(env, obs, mean), strict=True):
                    print(f"| {task_id} | {case} | {finger} | {row['solver']:.3f} | {row['v4'][0]:.3f} "
                          f"| {row['v4'][1]:+.3f} | {row['v3'][0]:.3f} | {row['v3'][1]:+.3f} "
                          f"| {row['last_vs_mean']:.3f} |")
                if case == "static" and task_id in FREE:
                    for _ in range(3):
                        sampler.step(env, up)
                    for _ in range(6):
                        obs, mean = sampler.step(env, still)
                    weights.append((task_id, *_weight_error(env, obs, mean)))
                start = time.perf_counter()
                for _ in range(100):
                    env.world._measure_pad_forces()
                cost.append((time.perf_counter() - start) / 100)
            finally:
                env.close()
    print("\n| task | weight error, field (last substep) | weight error, solver mean over substeps |")
    print("| --- | ---: | ---: |")
    for task_id, last, mean in weights:
        print(f"| {task_id} | {last:.3f} | {mean:.3f} |")
    print(f"\none contact read (both pads): {np.median(cost) * 1e3:.3f} ms; a substep mean needs 48 per control step")


if __name__ == "__main__":
    main()
