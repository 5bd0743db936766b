"""`cw-server render`: one PNG per modality and a contact sheet, for a state mid-insertion.

The scripted expert drives the plug until its tip is part-way into the socket, so every
tactile picture shows a real grasp and the point cloud shows plug and socket together.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cw_client.modalities import ALL_MODALITIES
from cw_server.data.experts.insertion import InsertionExpert
from cw_server.env import make_env
from cw_server.viz.figures import contact_sheet, modality_image, save_png

MAX_STEPS = 80


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="insertion_usb", help="task id (insertion tasks only so far)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNG files")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--depth", type=float, default=0.5,
                        help="fraction of the socket depth the plug tip should reach (0..1)")


def run(args: argparse.Namespace) -> int:
    env = make_env(args.task, modalities=ALL_MODALITIES, seed=args.seed)
    try:
        env.reset()
        expert = InsertionExpert(env.task)
        expert.reset(env.world, np.random.default_rng(args.seed))
        geometry = env.task.geometry
        socket_top = geometry.socket_depth
        goal_tip = socket_top - args.depth * geometry.socket_depth
        for step in range(MAX_STEPS):
            tip_bottom = env.world.object_pose()[2] - geometry.tip_size[2] / 2
            if tip_bottom <= goal_tip:
                break
            env.step(expert.act(env.world))
        obs = env.suite.observe(env.world)
    finally:
        env.close()
    args.out.mkdir(parents=True, exist_ok=True)
    pictures = {key: modality_image(key, obs[key]) for key in ALL_MODALITIES}
    for key, picture in pictures.items():
        save_png(picture, args.out / f"{key}.png")
    save_png(contact_sheet(pictures), args.out / "contact_sheet.png")
    print(f"wrote {len(pictures) + 1} PNG files to {args.out} (state after {step} expert steps; "
          f"right-finger normal force {float(obs['tactile_force_field_right'][..., 0].sum()):.1f} N)")
    return 0
