"""`cw-server render`: one PNG per modality and a contact sheet, for a state in contact.

The task's expert demonstrates the task once (without rendering); the state nearest to
`--fraction` of that demonstration in which the gel pads touch something is restored and
every modality rendered from it. The default, 0.85, catches the insertion tasks part-way
into the socket, the disassembly parts coming out and the screwing parts mid-turn.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from cw_client.shared.modalities import ALL_MODALITIES, tactile_force_field_key
from cw_server.data.demonstration import run_expert_episode
from cw_server.data.pairs import EXPERT_NOISE
from cw_server.env import make_env
from cw_server.viz.figures import contact_sheet, modality_image, save_png


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="insertion_usb", help="task id (see `cw-server tasks`)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNG files")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fraction", type=float, default=0.85,
                        help="how far into the expert's demonstration the rendered state lies (0..1)")


def _contact_step(states: list, target: int, min_force: float = 1.0) -> int:
    """The index nearest `target` whose gel pads carry at least `min_force` N in total."""
    touching = [i for i, state in enumerate(states) if state.pad_forces.sum() >= min_force]
    return min(touching, key=lambda i: abs(i - target)) if touching else target


def run(args: argparse.Namespace) -> int:
    if not 0.0 <= args.fraction <= 1.0:
        raise SystemExit("--fraction must lie in [0, 1]")
    demonstrator = make_env(args.task)
    try:
        episode = run_expert_episode(demonstrator, args.seed, EXPERT_NOISE, demonstrator.task.spec.max_episode_steps)
    finally:
        demonstrator.close()
    step = _contact_step(episode.states, round(args.fraction * episode.steps))
    env = make_env(args.task, modalities=ALL_MODALITIES, seed=args.seed)
    try:
        obs, _ = env.reset(options={"state": episode.states[step]})
    finally:
        env.close()
    args.out.mkdir(parents=True, exist_ok=True)
    pictures = {key: modality_image(key, obs[key]) for key in ALL_MODALITIES}
    for key, picture in pictures.items():
        save_png(picture, args.out / f"{key}.png")
    save_png(contact_sheet(pictures), args.out / "contact_sheet.png")
    force = float(obs[tactile_force_field_key("right")][..., 0].sum())
    print(f"wrote {len(pictures) + 1} PNG files to {args.out}: {args.task}, step {step} of a {episode.steps}-step "
          f"expert demonstration (seed {args.seed}); right-finger normal force {force:.1f} N")
    return 0
