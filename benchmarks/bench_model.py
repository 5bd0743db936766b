"""World-model and planner figures (issue 4), all measured in this run:

  * parameter counts of the 12 paper combinations at paper size, beside the paper's
    reported ranges (point cloud 1.6M-5.4M, image models 14M+);
  * planning latency per control step (CEM 100 x 8 elites x 4 iterations x horizon 6,
    median and p95 over real insertion_usb observations) for point cloud + force field
    and front + tactile RGB at paper size, beside one bare forward pass of the same model
    (encode one observation + one rollout of the 100 x 6 batch) timed in the same run;
    target: <= 50 ms median for point cloud + force field;
  * the same CEM step for the reference architecture exported to ONNX (contactworld-onnx/1,
    issue 14) and planned through onnxruntime (OnnxWorldModel, the server's path), beside
    torch in the same run: float32 on both, and each runtime's fastest precision (torch:
    int8 GRU; onnxruntime: float32 is its fastest for this graph, whose rollout is one ONNX
    GRU operator that neither dynamic quantisation nor the CPU provider's float16 covers);
  * training steps per second (batch 64, horizon 2) for the same models;
  * with `--study SPEC` instead: the reference study's cells (benchmarks/study.toml: each
    observation at the spec's declared scale, images at `--image-sizes`), their training
    steps/s at the spec's batch and threads and their CEM step, beside the shipped
    reference recipe (point cloud + force field at the same scale) in the same run, and
    what the spec's trainings would cost at those rates.

    python benchmarks/bench_model.py [--threads 2] [--plans 30] [--onnx-only]
    python benchmarks/bench_model.py --study benchmarks/study.toml [--image-sizes 128,96,64]
"""
from __future__ import annotations

import argparse
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import torch

from cw_client.shared.modalities import FRONT, MODALITY_SPECS, POINTCLOUD
from cw_server import make_env
from cw_server.cli.train import model_config
from cw_server.model.config import ModelConfig, paper_combinations
from cw_server.model.world_model import WorldModel, parameter_count
from cw_server.planning.cem import CEMConfig, CEMPlanner

PAPER_RANGES = {"pointcloud": "1.6M-5.4M", "wrist": "14M+", "front": "14M+"}
POINTCLOUD_FF = ModelConfig(visual=POINTCLOUD, tactile="force_field", action_dim=6)
FRONT_RGB = ModelConfig(visual=FRONT, tactile="rgb", action_dim=6)
# (model, rollout precision of the planner)
TIMED = {
    "pointcloud + force_field": (POINTCLOUD_FF, "float32"),
    "pointcloud + force_field, bf16": (POINTCLOUD_FF, "bfloat16"),
    "pointcloud + force_field, int8": (POINTCLOUD_FF, "int8"),
    "front + tactile_rgb": (FRONT_RGB, "float32"),
    "front + tactile_rgb, bf16": (FRONT_RGB, "bfloat16"),
    "front + tactile_rgb, int8": (FRONT_RGB, "int8"),
}


def _observations(modalities: tuple[str, ...], count: int) -> list[dict[str, np.ndarray]]:
    env = make_env("insertion_usb", modalities=modalities, seed=0)
    try:
        obs, _ = env.reset()
        frames = [obs]
        for _ in range(count - 1):
            obs, *_ = env.step(np.array([0.0, 0.0, -0.3, 0.0, 0.0, 0.0]))
            frames.append(obs)
        return frames
    finally:
        env.close()


def _percentiles(samples: list[float]) -> tuple[float, float]:
    return float(np.median(samples)), float(np.percentile(samples, 95))


def _timed_plans(model, planner: CEMPlanner, config: ModelConfig, plans: int) -> dict:
    """Median/p95 of `plans` CEM steps of `planner` and of the bare forward pass (encode one
    observation, roll 100 candidates out) of `model`, on the same observations."""
    frames = _observations(config.modalities, plans + 1)
    planner.reset(frames[-1])
    planner.plan(frames[0])  # warm-up
    plan_ms = []
    for obs in frames[:plans]:
        start = time.perf_counter()
        planner.plan(obs)
        plan_ms.append((time.perf_counter() - start) * 1e3)
    bare_ms = []
    actions = torch.zeros(CEMConfig().samples, CEMConfig().horizon, config.action_dim)
    with torch.inference_mode():
        for obs in frames[:plans]:
            batch = {k: torch.from_numpy(np.asarray(v)[None]) for k, v in obs.items()}
            start = time.perf_counter()
            z = model.encode(batch)
            model.rollout(z.expand(actions.shape[0], -1), actions)
            bare_ms.append((time.perf_counter() - start) * 1e3)
    return {"plan": _percentiles(plan_ms), "bare": _percentiles(bare_ms)}


def _latency(config: ModelConfig, precision: str, plans: int) -> dict:
    torch.manual_seed(0)
    model = WorldModel(config).eval()
    planner = CEMPlanner(model, CEMConfig(rollout_precision=precision))
    return {**_timed_plans(model, planner, config, plans), "latent": model.latent_size}


def _onnx_latency(config: ModelConfig, plans: int, threads: int) -> dict:
    """The CEM step of `config`'s reference model exported to ONNX and run by onnxruntime."""
    from cw_server.model.onnx.export import reference_graphs, reference_manifest
    from cw_server.model.onnx.format import archive_bytes
    from cw_server.model.onnx.runtime import SessionLimits, load_onnx_checkpoint

    torch.manual_seed(0)
    model = WorldModel(config).eval()  # the same weights as _latency's (same seed)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "model.tar"
        path.write_bytes(archive_bytes(reference_manifest(model, None, {}), reference_graphs(model)))
        onnx_model = load_onnx_checkpoint(path, session=SessionLimits(threads=threads)).model
    return {**_timed_plans(onnx_model, CEMPlanner(onnx_model), config, plans), "latent": model.latent_size}


def _training_rate(config: ModelConfig, steps: int = 3, batch: int = 64, horizon: int = 2) -> float:
    torch.manual_seed(0)
    model = WorldModel(config).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4)
    obs = {}
    for key in config.modalities:
        spec = MODALITY_SPECS[key]
        shape = (batch, horizon + 1, *spec.shape)
        obs[key] = (torch.randint(0, 256, shape, dtype=torch.uint8) if spec.dtype == np.uint8
                    else torch.randn(shape))
    data = {"obs": obs, "action": torch.rand(batch, horizon, config.action_dim) * 2 - 1}
    model.losses(data)["total"].backward()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        optimizer.zero_grad()
        model.losses(data)["total"].backward()
        optimizer.step()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--plans", type=int, default=30)
    parser.add_argument("--onnx-only", action="store_true",
                        help="only the torch-vs-onnxruntime CEM step of point cloud + force field")
    parser.add_argument("--study", type=Path, help="a study spec (benchmarks/study.toml): time its cells instead")
    parser.add_argument("--image-sizes", default="128,96,64", help="with --study: image resolutions to time")
    parser.add_argument("--train-steps", type=int, default=5, help="with --study: timed training steps per cell")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.study is not None:
        _study_table(args.study, [int(v) for v in args.image_sizes.split(",")], args.plans, args.train_steps)
        return
    if args.onnx_only:
        _onnx_table(args.threads, args.plans)
        return
    print("parameters at paper size (latent 512, IMPALA 16/32/32 at 256 px, PointNet 64-512, taxel MLP 64)")
    print(f"{'visual':<12}{'none':>10}{'+depth':>10}{'+rgb':>10}{'+ff':>10}   paper")
    configs = paper_combinations(6)
    for row in range(3):
        cells = configs[row * 4 : row * 4 + 4]
        counts = "".join(f"{parameter_count(c) / 1e6:>9.2f}M" for c in cells)
        print(f"{cells[0].visual:<12}{counts}   {PAPER_RANGES[cells[0].visual]}")
    print()
    print(f"planning latency per control step, {args.threads} threads, {args.plans} plans (ms)")
    print(f"{'model':<32}{'latent':>7}{'plan median':>13}{'plan p95':>10}{'bare fwd median':>17}{'bare p95':>10}"
          f"{'train steps/s':>15}")
    rates = {}
    for name, (config, precision) in TIMED.items():
        r = _latency(config, precision, args.plans)
        rate = rates.setdefault(config, _training_rate(config))
        print(f"{name:<32}{r['latent']:>7}{r['plan'][0]:>13.1f}{r['plan'][1]:>10.1f}{r['bare'][0]:>17.1f}"
              f"{r['bare'][1]:>10.1f}{rate:>15.2f}")

    print()
    _onnx_table(args.threads, args.plans)


def _study_table(spec_path: Path, image_sizes: list[int], plans: int, train_steps: int) -> None:
    """Training and planning rates of a study spec's observations at its declared scale."""
    spec = tomllib.loads(spec_path.read_text())
    train = spec["train"]
    scale = dict(latent_dim=train["latent_dim"], taxel_dim=train["taxel_dim"],
                 pointnet_widths=tuple(train["pointnet_widths"]))
    threads, batch, steps = int(train.get("threads", 1)), int(train["batch"]), int(train["steps"])
    torch.set_num_threads(threads)
    cells_per_observation = len(spec["tasks"]) * len(spec["seeds"])
    extra = {}
    for cell in spec.get("extra_cells", []):
        extra[cell["modalities"]] = extra.get(cell["modalities"], 0) + 1
    print(f"study scale of {spec_path}: latent {scale['latent_dim']}, taxel {scale['taxel_dim']}, PointNet "
          f"{scale['pointnet_widths']}; training batch {batch}, {threads} thread(s), {steps} steps a cell; "
          f"CEM 100 x 8 x 4, H 6, {plans} plans")
    print(f"{'observations':<40}{'image':>6}{'params':>9}{'train steps/s':>15}{'plan median ms':>16}"
          f"{'CPU-h to train its cells':>26}")
    rows = [(m, size) for m in spec["observations"] for size in (image_sizes if m in ("wrist", "front") else [None])]
    for modalities, size in [("pointcloud,tactile_force_field_right", None), *rows]:
        keys = tuple(modalities.split(","))
        config = model_config(keys, 6, **scale, **({"image_size": size} if size else {}))
        rate = _training_rate(config, steps=train_steps, batch=batch)
        plan = _latency(config, "float32", plans)["plan"][0]
        cells = cells_per_observation + extra.get(modalities, 0)
        print(f"{modalities:<40}{size or '-':>6}{parameter_count(config) / 1e6:>8.2f}M{rate:>15.2f}{plan:>16.1f}"
              f"{cells * steps / rate / 3600 * threads:>26.2f}")
    print("(first row: the shipped reference recipe, the baseline of this run; its cells are counted again below)")


def _onnx_table(threads: int, plans: int) -> None:
    print(f"reference architecture pc + FF, CEM step: torch vs onnxruntime, {threads} threads, {plans} plans (ms)")
    print(f"{'runtime, precision':<32}{'plan median':>13}{'plan p95':>10}{'bare fwd median':>17}{'bare p95':>10}")
    rows = {"torch, float32": _latency(POINTCLOUD_FF, "float32", plans),
            "torch, int8 (its fastest)": _latency(POINTCLOUD_FF, "int8", plans),
            "onnxruntime, float32": _onnx_latency(POINTCLOUD_FF, plans, threads)}
    for name, r in rows.items():
        print(f"{name:<32}{r['plan'][0]:>13.1f}{r['plan'][1]:>10.1f}{r['bare'][0]:>17.1f}{r['bare'][1]:>10.1f}")


if __name__ == "__main__":
    main()
