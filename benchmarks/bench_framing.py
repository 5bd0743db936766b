"""How much of the front camera and the point cloud shows each task (issue 9, finding 7).

Per task, for the framing before issue 9 (one front camera for all tasks, a 60 x 70 x 45 cm
crop, a 128 x 128 point-cloud render) and the task's view now (192 x 192) (`cw_server.sim.view`), in the same
run: front-image (256 x 256) pixels and point-cloud (1024) points on the manipulated object and on its
counterpart (`cw_server.sim.framing`) and how many of the 1024 points are distinct, at reset and at the end of
the expert's
demonstration (plug seated, part out, ball in the bin, ...), so a crop that lost the
object on its way would show.

    python benchmarks/bench_framing.py [--tasks all] [--seed 1000000]
"""
from __future__ import annotations

import argparse

from cw_server import make_env
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import EXPERT_NOISE
from cw_server.sim.cameras import CameraPose, CameraSpec
from cw_server.sim.framing import FramingCounts, image_counts, pointcloud_counts
from cw_server.sim.observations import CAMERA, POINTCLOUD_CAMERA
from cw_server.sim.pointcloud import Workspace
from cw_server.tasks.registry import TASKS

OLD_FRONT_POSE = CameraPose(eye=(0.95, 0.15, 0.16), target=(0.5, 0.0, 0.05), up=(0.0, 0.0, 1.0))
OLD_WORKSPACE = Workspace(low=(0.25, -0.35, 0.003), high=(0.85, 0.35, 0.45))
OLD_POINTCLOUD_CAMERA = CameraSpec(width=128, height=128)


def _counts(world, pose: CameraPose, workspace: Workspace,
            cloud_camera: CameraSpec) -> tuple[FramingCounts, FramingCounts]:
    return image_counts(world, CAMERA, pose), pointcloud_counts(world, cloud_camera, pose, workspace)


def _cells(image: FramingCounts, cloud: FramingCounts) -> str:
    return (f"{image.object} / {image.counterpart} | {cloud.object} / {cloud.counterpart} "
            f"({100 * cloud.task_fraction:.1f} %, {cloud.distinct} distinct)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seed", type=int, default=1_000_000, help="episode seed (default: the first held-out one)")
    args = parser.parse_args()
    task_ids = sorted(TASKS) if args.tasks == "all" else args.tasks.split(",")
    print("front pixels object / counterpart | point-cloud points object / counterpart (share on the task)\n")
    print("| task | state | old framing | new framing |\n| --- | --- | --- | --- |")
    for task_id in task_ids:
        env = make_env(task_id)
        try:
            view = env.task.spec.view
            framings = {"old": (OLD_FRONT_POSE, OLD_WORKSPACE, OLD_POINTCLOUD_CAMERA),
                        "new": (env.suite.front_pose, view.workspace(), POINTCLOUD_CAMERA)}
            env.reset(seed=args.seed)
            rows = {"reset": {name: _counts(env.world, *f) for name, f in framings.items()}}
            episode = run_expert_episode(env, args.seed, EXPERT_NOISE, env.task.spec.max_episode_steps)
            rows[f"end ({episode.steps} steps)"] = {name: _counts(env.world, *f) for name, f in framings.items()}
        finally:
            env.close()
        for state, counts in rows.items():
            print(f"| {task_id} | {state} | {_cells(*counts['old'])} | {_cells(*counts['new'])} |", flush=True)


if __name__ == "__main__":
    main()
