"""Tactile force field v2 against the solver (issue 9, finding 5), old and new formula in one run.

Per task, one noisy expert episode (training-split seed 0, the expert noise of the benchmark
pairs); after every control step each pad's sensor reads its contact once and both formulas
are evaluated on the same taxel kinematics:

  * v1, the original TacSL constants kept here only as the baseline: f_n = k_n d per taxel
    with k_n = 1 N/mm on the TACTO push depth, shear capped by mu = 2;
  * v2, `cw_server.sim.tactile.force_field`: the solver's pad force distributed over the
    penetrated taxels, shear capped by PyBullet's own friction coefficient.

The truth is PyBullet's solver: the normal force summed over its contact points on the gel
link (`world.pad_forces`) and, for reference, its friction force on the pad. Printed per
task and formula: summed normal / solver force (median and range over pad-steps with at
least 1 N), steps with a field but no solver contact and the reverse, the largest per-taxel
|shear| / normal and pad |net shear| / (mu F), |net shear| / F (to hold against the solver's
own |friction| / F, printed per task), and left / right normal totals where both pads grip
(>= 5 N each), beside the solver's own left / right.

    python benchmarks/bench_tactile.py [--tasks insertion_usb,disassembly_barbed_spike,...] [--steps 150]
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse

import numpy as np

from cw_client.modalities import FINGERS
from cw_server import make_env
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import EXPERT_NOISE
from cw_server.data.splits import Split, episode_seed
from cw_server.sim.tactile.force_field import TaxelKinematics, penalty_force_field
from cw_server.sim.tactile.sensor import TactileSensor

DEFAULT_TASKS = "insertion_usb,insertion_peg,disassembly_barbed_spike,exploration_sorting_normal,screwing_valve"
TOUCH = 1.0  # N of solver force for a pad-step to count as touching
GRIP = 5.0  # N on each pad for a step to count as a two-finger grasp


def tacsl_v1(kinematics: TaxelKinematics, sensor_rotation: np.ndarray) -> np.ndarray:
    """The force field before v2 (baseline only): k_n = 1 N/mm, k_t = 0.1 N/(mm/s), mu = 2."""
    f_normal = 1.0 * kinematics.penetration * 1e3
    velocity = kinematics.relative_velocity * 1e3
    n = kinematics.normal
    tangential = velocity - np.sum(velocity * n, axis=-1, keepdims=True) * n
    speed = np.linalg.norm(tangential, axis=-1)
    magnitude = np.minimum(0.1 * speed, 2.0 * f_normal)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(speed[..., None] > 1e-9, tangential / speed[..., None], 0.0)
    shear = -magnitude[..., None] * direction
    touching = f_normal > 0.0
    return np.stack([f_normal, (shear @ sensor_rotation[:, 0]) * touching,
                     (shear @ sensor_rotation[:, 1]) * touching], axis=-1).astype(np.float32)


def _solver_friction(world, finger: str) -> float:
    """|net friction force| PyBullet's solver applied on the pad in the last substep (N)."""
    points = world.client.getContactPoints(bodyA=world.robot.body, linkIndexA=world.robot.fingers[finger].gel)
    net = sum((c[10] * np.array(c[11]) + c[12] * np.array(c[13]) for c in points), np.zeros(3))
    return float(np.linalg.norm(net))


class Recorder:
    """Both formulas' pad totals after each control step, beside the solver's."""

    def __init__(self, env) -> None:
        self.world = env.world
        self.sensors = {finger: TactileSensor(env.world, finger) for finger in FINGERS}
        self.rows: list[dict] = []

    def __call__(self) -> None:
        row: dict = {}
        for finger, sensor in self.sensors.items():
            snapshot = sensor.read_contact()
            kinematics = sensor.kinematics(snapshot)
            solver = snapshot.normal_force
            fields = {"v1": tacsl_v1(kinematics, snapshot.camera_rotation),
                      "v2": penalty_force_field(kinematics, solver, snapshot.camera_rotation)}
            mu = float(kinematics.friction.max())
            for name, field in fields.items():
                normal, shear = field[..., 0].astype(float), field[..., 1:].astype(float)
                per_taxel = np.linalg.norm(shear, axis=-1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    ratio = np.where(normal > 0, per_taxel / normal, 0.0)
                row[finger, name] = dict(normal=normal.sum(), taxel_ratio=float(ratio.max()),
                                         net_shear=float(np.linalg.norm(shear.sum(axis=(0, 1)))))
            row[finger, "solver"] = dict(normal=solver, friction=_solver_friction(self.world, finger), mu=mu)
        self.rows.append(row)


def _summary(rows: list[dict], name: str) -> dict:
    ratios, shears, ghost, missed, taxel, net, sides = [], [], 0, 0, 0.0, 0.0, []
    for row in rows:
        for finger in FINGERS:
            solver, field = row[finger, "solver"], row[finger, name]
            if solver["normal"] <= 0.0 and field["normal"] > 0.0:
                ghost += 1
            if solver["normal"] >= TOUCH:
                if field["normal"] <= 0.0:
                    missed += 1
                else:
                    ratios.append(field["normal"] / solver["normal"])
                    shears.append(field["net_shear"] / solver["normal"])
            if field["normal"] > 0.0:
                taxel = max(taxel, field["taxel_ratio"])
                if solver["normal"] > 0.0 and solver["mu"] > 0.0:
                    net = max(net, field["net_shear"] / (solver["mu"] * solver["normal"]))
        left, right = row["left", name]["normal"], row["right", name]["normal"]
        if min(row["left", "solver"]["normal"], row["right", "solver"]["normal"]) >= GRIP and right > 0.0:
            sides.append(left / right)
    return dict(ratios=np.array(ratios), shears=np.array(shears), ghost=ghost, missed=missed, taxel=taxel, net=net,
                sides=np.array(sides))


def _solver_row(rows: list[dict]) -> str:
    """The truth in the table's columns: the solver's |friction| / F and its own left / right."""
    touching = [row[f, "solver"] for row in rows for f in FINGERS if row[f, "solver"]["normal"] >= TOUCH]
    friction = np.array([p["friction"] / p["normal"] for p in touching])
    limit = max((p["friction"] / (p["mu"] * p["normal"]) for p in touching if p["mu"] > 0.0), default=0.0)
    sides = np.array([row["left", "solver"]["normal"] / row["right", "solver"]["normal"] for row in rows
                      if min(row["left", "solver"]["normal"], row["right", "solver"]["normal"]) >= GRIP])
    return f"{len(touching)} | 1 | - | - | - | {limit:.2f} | {_spread(friction)} | {_spread(sides)}"


def _spread(values: np.ndarray) -> str:
    if values.size == 0:
        return "-"
    return f"{np.median(values):.2f} [{values.min():.2f}, {values.max():.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=DEFAULT_TASKS)
    parser.add_argument("--steps", type=int, default=150, help="control steps per episode at most")
    args = parser.parse_args()
    print("| task | formula | pad-steps >= 1 N | sum normal / solver: median [min, max] | field, no solver contact "
          "| solver contact, no field | max taxel shear / normal | max net shear / (mu F) | net shear / F "
          "| left / right (grasp steps) |")
    print("| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | --- | --- |")
    notes = []
    for task_id in args.tasks.split(","):
        env = make_env(task_id)
        recorder = Recorder(env)
        try:
            run_expert_episode(env, episode_seed(Split.TRAIN, 0), EXPERT_NOISE, args.steps, on_step=recorder)
        finally:
            env.close()
        rows = recorder.rows
        for name in ("v1", "v2"):
            s = _summary(rows, name)
            print(f"| {task_id} | {name} | {s['ratios'].size + s['missed']} | {_spread(s['ratios'])} | {s['ghost']} "
                  f"| {s['missed']} | {s['taxel']:.2f} | {s['net']:.2f} | {_spread(s['shears'])} "
                  f"| {_spread(s['sides'])} |")
        print(f"| {task_id} | solver | {_solver_row(rows)} |")
        mus = sorted({round(row[f, "solver"]["mu"], 3) for row in rows for f in FINGERS} - {0.0})
        notes.append(f"{task_id}: {len(rows)} steps, mu (gel x touched link) {mus}")
    print("\n" + "; ".join(notes))

if __name__ == "__main__":
    main()
