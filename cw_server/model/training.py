"""Training the reference world model on a demonstration dataset, resumably.

Windows of 1 + horizon consecutive frames (context 1, the paper's train horizon 2) are
drawn from the training episodes; a fixed, seeded fraction of whole episodes is held out
for the validation loss (episode-disjoint). Normalisation statistics come from the
training episodes only and travel inside the checkpoint. Every `checkpoint_every` steps a
checkpoint folder is written with the model (the server's safe format) and the exact
training state (optimizer moments, random generator states, step) beside it, so a
resumed run continues bit-for-bit where the last checkpoint left off.
"""
from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from cw_client.shared.atomic import atomic_write
from cw_server.data.dataset import load_dataset
from cw_server.model.checkpoint import load_checkpoint, save_checkpoint
from cw_server.model.config import ModelConfig
from cw_server.model.world_model import WorldModel, compute_normalisation, normalisation_keys

METRIC_FIELDS = ("step", "split", "total", "prediction", "regulariser", "similarity", "inverse_dynamics",
                 "steps_per_s", "elapsed_s")
STATE_DIR = "train_state"  # beside the checkpoints: a checkpoint folder holds only the model
NORMALISATION_FRAMES = 20_000
MAX_IN_MEMORY_BYTES = 8 * 2**30


@dataclass(frozen=True)
class TrainConfig:
    data: Path
    out: Path
    model: ModelConfig
    steps: int = 100_000
    batch: int = 64
    lr: float = 1e-4
    weight_decay: float = 1e-4
    horizon: int = 2
    seed: int = 0
    device: str = "cpu"
    val_fraction: float = 0.1
    val_batches: int = 4
    log_every: int = 100
    checkpoint_every: int = 1000

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 2 or self.horizon < 1 or self.log_every < 1 or self.checkpoint_every < 1:
            raise ValueError("steps >= 1, batch >= 2, horizon >= 1, log_every >= 1 and checkpoint_every >= 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError("val_fraction must lie in [0, 1)")

    def identity(self) -> dict:
        """What must match for a run to be resumed (everything but the step target)."""
        data = {k: v for k, v in asdict(self).items() if k not in ("steps", "out", "model")}
        data["data"] = str(self.data)
        data["model"] = self.model.to_dict()
        return data


class TrainingData:
    """The dataset's needed arrays in memory, split into training and validation episodes."""

    def __init__(self, config: TrainConfig) -> None:
        dataset = load_dataset(config.data)
        self.manifest = dataset.manifest
        keys = ("action",) + config.model.modalities
        missing = [k for k in keys if k not in dataset.keys]
        if missing:
            raise ValueError(f"{config.data} lacks {missing}; it holds {list(dataset.keys)}")
        size = sum(int(np.prod(dataset.data[k].shape)) * dataset.data[k].dtype.itemsize for k in keys)
        if size > MAX_IN_MEMORY_BYTES:
            raise ValueError(f"{size / 2**30:.1f} GiB of training arrays exceed the "
                             f"{MAX_IN_MEMORY_BYTES / 2**30:.0f} GiB this trainer loads into memory")
        self.arrays = {k: np.asarray(dataset.data[k][: dataset.num_frames]) for k in keys}
        action_dim = self.arrays["action"].shape[1]
        if action_dim != config.model.action_dim:
            raise ValueError(f"the dataset's actions are {action_dim}-D, the model expects {config.model.action_dim}")
        rng = np.random.default_rng(config.seed)
        episodes = rng.permutation(dataset.num_episodes)
        held_out = int(round(config.val_fraction * dataset.num_episodes))
        if dataset.num_episodes - held_out < 1:
            raise ValueError("no training episodes left after the validation split")
        self.val_episodes = np.sort(episodes[:held_out])
        self.train_episodes = np.sort(episodes[held_out:])
        ends = dataset.episode_ends
        starts = np.concatenate([[0], ends[:-1]])
        self.windows = {split: self._windows(starts, ends, chosen, config.horizon)
                        for split, chosen in (("train", self.train_episodes), ("val", self.val_episodes))}
        if len(self.windows["train"]) == 0:
            raise ValueError(f"no training episode is longer than the horizon {config.horizon}")
        self.horizon = config.horizon
        self.train_frames = np.concatenate([np.arange(starts[e], ends[e]) for e in self.train_episodes])

    @staticmethod
    def _windows(starts: np.ndarray, ends: np.ndarray, episodes: np.ndarray, horizon: int) -> np.ndarray:
        """First-frame indices t of every window t..t+horizon inside one episode."""
        spans = [np.arange(starts[e], ends[e] - horizon) for e in episodes if ends[e] - starts[e] > horizon]
        return np.concatenate(spans) if spans else np.zeros(0, dtype=np.int64)

    def normalisation(self, model_config: ModelConfig, rng: np.random.Generator) -> dict:
        frames = self.train_frames
        if len(frames) > NORMALISATION_FRAMES:
            frames = np.sort(rng.choice(frames, NORMALISATION_FRAMES, replace=False))
        return compute_normalisation({key: self.arrays[key][frames] for key in normalisation_keys(model_config)})

    def batch(self, split: str, rng: np.random.Generator, size: int, device: str) -> dict:
        firsts = rng.choice(self.windows[split], size=size)
        frames = firsts[:, None] + np.arange(self.horizon + 1)[None, :]
        obs = {}
        for key, array in self.arrays.items():
            if key == "action":
                continue
            obs[key] = torch.from_numpy(np.ascontiguousarray(array[frames])).to(device)
        action = torch.from_numpy(np.ascontiguousarray(self.arrays["action"][frames[:, :-1]])).to(device)
        return {"obs": obs, "action": action.float()}


def _state_files(out: Path, name: str) -> tuple[Path, Path]:
    """Optimizer/RNG tensors and the JSON (written last: it marks the checkpoint complete)."""
    return out / STATE_DIR / f"{name}.safetensors", out / STATE_DIR / f"{name}.json"


def _checkpoints(out: Path) -> list[Path]:
    folder = out / "checkpoints"
    done = [p for p in folder.glob("step_*") if _state_files(out, p.name)[1].exists()] if folder.exists() else []
    return sorted(done, key=lambda p: int(p.name.split("_")[1]))


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    state = optimizer.state_dict()
    tensors = {f"optimizer.{index}.{name}": value.detach().clone()
               for index, entry in state["state"].items() for name, value in entry.items()}
    return tensors, {"param_groups": state["param_groups"], "state_keys": {
        str(index): sorted(entry) for index, entry in state["state"].items()}}


def _restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state = {int(index): {name: tensors[f"optimizer.{index}.{name}"] for name in names}
             for index, names in meta["state_keys"].items()}
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def _save(run: Run, step: int) -> Path:
    folder = run.config.out / "checkpoints" / f"step_{step:07d}"
    provenance = {"data": str(run.config.data), "data_manifest": run.data.manifest and {
        k: run.data.manifest.get(k) for k in ("task", "split", "episode_seeds", "noise", "modalities")},
        "steps": step, "seed": run.config.seed, "train_config": run.config.identity()}
    task = run.data.manifest.get("task") if run.data.manifest else None
    save_checkpoint(run.model, folder, provenance, task=task, overwrite=True)
    tensors, optimizer_meta = _optimizer_tensors(run.optimizer)
    tensors["rng.torch"] = torch.get_rng_state()
    weights, marker = _state_files(run.config.out, folder.name)
    weights.parent.mkdir(exist_ok=True)
    save_file(tensors, str(weights))
    state = {"step": step, "identity": run.config.identity(), "optimizer": optimizer_meta,
             "rng.numpy": run.rng.bit_generator.state}
    atomic_write(marker, json.dumps(state).encode())
    return folder


@dataclass
class Run:
    config: TrainConfig
    data: TrainingData
    model: WorldModel
    optimizer: torch.optim.Optimizer
    rng: np.random.Generator
    step: int = 0
    history: list[dict] = field(default_factory=list)


def _start(config: TrainConfig) -> Run:
    data = TrainingData(config)
    previous = _checkpoints(config.out)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if previous:
        last = previous[-1]
        weights, marker = _state_files(config.out, last.name)
        state = json.loads(marker.read_text())
        if state["identity"] != json.loads(json.dumps(config.identity())):
            raise ValueError(f"{config.out} holds a run with other settings; use the same settings or another --out")
        model = load_checkpoint(last).model.to(config.device).train()
        optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        tensors = load_file(str(weights))
        _restore_optimizer(optimizer, tensors, state["optimizer"])
        torch.set_rng_state(tensors["rng.torch"])
        rng.bit_generator.state = state["rng.numpy"]
        return Run(config, data, model, optimizer, rng, step=state["step"])
    model = WorldModel(config.model)
    model.set_normalisation(data.normalisation(config.model, rng))
    model.to(config.device).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    return Run(config, data, model, optimizer, rng)


def _truncate_metrics(out: Path, step: int) -> None:
    path = out / "metrics.csv"
    if not path.exists():
        return
    with path.open() as handle:
        rows = [row for row in csv.DictReader(handle) if int(row["step"]) <= step]
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=METRIC_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _validation(run: Run) -> dict[str, float]:
    if len(run.data.windows["val"]) == 0:
        return {}
    generator = np.random.default_rng(run.config.seed + 1)  # the same validation batches every time
    totals: dict[str, float] = {}
    run.model.eval()
    torch_state = torch.get_rng_state()
    with torch.no_grad():
        for _ in range(run.config.val_batches):
            losses = run.model.losses(run.data.batch("val", generator, run.config.batch, run.config.device))
            for name, value in losses.items():
                totals[name] = totals.get(name, 0.0) + float(value) / run.config.val_batches
    torch.set_rng_state(torch_state)  # validation must not change the training stream
    run.model.train()
    return totals


def train(config: TrainConfig, stream: TextIO | None = sys.stderr) -> Run:
    """Train to `config.steps` (continuing a previous run in `config.out` if there is one)."""
    config.out.mkdir(parents=True, exist_ok=True)
    run = _start(config)
    if len(run.data.windows["val"]) == 0 and stream is not None:
        print(f"warning: the validation split is empty ({len(run.data.val_episodes)} of "
              f"{len(run.data.val_episodes) + len(run.data.train_episodes)} episodes held out at val_fraction "
              f"{config.val_fraction}, none longer than the horizon {config.horizon}): metrics.csv will have no "
              "validation loss; collect more episodes or raise --val-fraction", file=stream, flush=True)
    _truncate_metrics(config.out, run.step)
    start, window_start, window_steps = time.perf_counter(), time.perf_counter(), 0
    sums: dict[str, float] = {}
    while run.step < config.steps:
        batch = run.data.batch("train", run.rng, config.batch, config.device)
        losses = run.model.losses(batch)
        run.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        run.optimizer.step()
        run.step += 1
        window_steps += 1
        for name, value in losses.items():
            sums[name] = sums.get(name, 0.0) + float(value.detach())
        if run.step % config.log_every == 0 or run.step == config.steps:
            rate = window_steps / (time.perf_counter() - window_start)
            elapsed = time.perf_counter() - start
            rows = [{"step": run.step, "split": "train", **{k: v / window_steps for k, v in sums.items()},
                     "steps_per_s": rate, "elapsed_s": elapsed}]
            validation = _validation(run)
            if validation:
                rows.append({"step": run.step, "split": "val", **validation, "steps_per_s": "", "elapsed_s": elapsed})
            _append_metrics(config.out, rows)
            run.history += rows
            if stream is not None:
                val = f", val {validation['total']:.4f}" if validation else ""
                eta = (config.steps - run.step) / max(rate, 1e-9)
                print(f"step {run.step}/{config.steps}: train {rows[0]['total']:.4f}{val}, {rate:.1f} steps/s, "
                      f"ETA {eta / 60:.1f} min", file=stream, flush=True)
            sums, window_start, window_steps = {}, time.perf_counter(), 0
        if run.step % config.checkpoint_every == 0 or run.step == config.steps:
            _save(run, run.step)
    return run


def _append_metrics(out: Path, rows: list[dict]) -> None:
    path = out / "metrics.csv"
    new = not path.exists()
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=METRIC_FIELDS)
        if new:
            writer.writeheader()
        writer.writerows(rows)


def latest_checkpoint(out: Path) -> Path | None:
    done = _checkpoints(out)
    return done[-1] if done else None
