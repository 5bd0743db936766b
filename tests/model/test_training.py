"""`cw-train` on a real (tiny) dataset: the loss falls, runs resume exactly, splits are disjoint."""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest
import torch
import zarr

from cw_client.shared.modalities import POINTCLOUD, tactile_force_field_key
from cw_server.cli.train import main as cw_train
from cw_server.cli.train import model_config
from cw_server.data.collector import CollectConfig, collect
from cw_server.model.checkpoint import load_checkpoint
from cw_server.model.config import ConfigError
from cw_server.model.training import TrainConfig, latest_checkpoint, train

FORCE = tactile_force_field_key("right")
TINY = dict(latent_dim=24, taxel_dim=8, pointnet_widths=(16, 32, 48))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "usb.zarr"
    collect(CollectConfig(task="insertion_usb", out=path, episodes=4, modalities=(POINTCLOUD, FORCE), progress=False),
            stream=None)
    return path


def _config(dataset, out, steps, **overrides) -> TrainConfig:
    model = model_config((POINTCLOUD, FORCE), 6, **TINY)
    values = dict(data=dataset, out=out, model=model, steps=steps, batch=16, seed=0, lr=1e-3, val_fraction=0.25,
                  log_every=10, checkpoint_every=10)
    values.update(overrides)
    return TrainConfig(**values)


def _weights(path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).model.state_dict()


def test_a_short_run_lowers_the_training_loss_and_logs_train_and_validation(dataset, tmp_path):
    run = train(_config(dataset, tmp_path / "run", 60), stream=None)
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    train_rows = [float(r["total"]) for r in rows if r["split"] == "train"]
    assert {r["split"] for r in rows} == {"train", "val"} and len(train_rows) == 6
    assert train_rows[-1] < 0.8 * train_rows[0]
    assert set(run.data.train_episodes).isdisjoint(run.data.val_episodes) and len(run.data.val_episodes) == 1
    loaded = load_checkpoint(latest_checkpoint(tmp_path / "run"))
    assert loaded.metadata["task"] == "insertion_usb" and loaded.metadata["provenance"]["steps"] == 60
    state = loaded.model.state_dict()
    mean = state[next(k for k in state if POINTCLOUD in k and "mean" in k)]
    assert not torch.allclose(mean, torch.zeros_like(mean)), "normalisation statistics travel in the checkpoint"


def test_an_empty_validation_split_is_warned_about(dataset, tmp_path):
    stream = io.StringIO()
    run = train(_config(dataset, tmp_path / "run", 1, val_fraction=0.1), stream=stream)  # 0.1 x 4 episodes -> none
    assert len(run.data.val_episodes) == 0
    assert stream.getvalue().startswith("warning: the validation split is empty (0 of 4 episodes held out")
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert {r["split"] for r in rows} == {"train"}
    quiet = io.StringIO()
    train(_config(dataset, tmp_path / "split", 1), stream=quiet)  # 0.25 x 4: one validation episode
    assert "warning" not in quiet.getvalue()


def test_a_resumed_run_ends_with_the_same_weights_as_an_uninterrupted_one(dataset, tmp_path):
    train(_config(dataset, tmp_path / "straight", 30), stream=None)
    train(_config(dataset, tmp_path / "resumed", 20), stream=None)
    train(_config(dataset, tmp_path / "resumed", 30), stream=None)  # continues from step 20
    straight = _weights(latest_checkpoint(tmp_path / "straight"))
    resumed = _weights(latest_checkpoint(tmp_path / "resumed"))
    for name in straight:
        torch.testing.assert_close(resumed[name], straight[name], rtol=0, atol=0, msg=name)
    steps = [int(r["step"]) for r in csv.DictReader((tmp_path / "resumed" / "metrics.csv").open())
             if r["split"] == "train"]
    assert steps == [10, 20, 30], "no metric row is duplicated or lost by the resume"


def test_same_seed_and_data_give_the_same_weights_and_another_seed_does_not(dataset, tmp_path):
    weights = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        train(_config(dataset, tmp_path / name, 10, seed=seed), stream=None)
        weights[name] = _weights(latest_checkpoint(tmp_path / name))
    assert all(torch.equal(weights["a"][k], weights["b"][k]) for k in weights["a"])
    assert not all(torch.equal(weights["a"][k], weights["c"][k]) for k in weights["a"])


def test_resuming_with_other_settings_is_refused(dataset, tmp_path):
    train(_config(dataset, tmp_path / "run", 10), stream=None)
    with pytest.raises(ValueError, match="other settings"):
        train(_config(dataset, tmp_path / "run", 20, lr=5e-4), stream=None)


def test_the_command_line_trains_and_rejects_bad_modalities(dataset, tmp_path, capsys):
    args = ["--data", str(dataset), "--out", str(tmp_path / "cli"), "--steps", "10", "--batch", "8", "--log-every", "5",
            "--latent-dim", "24", "--taxel-dim", "8", "--pointnet-widths", "16,32,48"]
    assert cw_train(args + ["--modalities", f"{POINTCLOUD},{FORCE}"]) == 0
    checkpoint = latest_checkpoint(tmp_path / "cli")
    assert checkpoint is not None
    # the checkpoint declares its demonstrations' action range, read here from the dataset's
    # own arrays (insertion_usb's expert stays far inside the unit box)
    actions = zarr.open_group(str(dataset), mode="r")["data"]["action"][:]
    declared = np.array(load_checkpoint(checkpoint).model.config.action_range)
    assert np.all(declared >= np.abs(actions).max(axis=0)) and np.all(declared - np.abs(actions).max(axis=0) <= 0.01)
    assert declared.max() < 0.5
    assert cw_train(args + ["--modalities", POINTCLOUD, "--out", str(tmp_path / "full"), "--action-range", "full"]) == 0
    assert load_checkpoint(latest_checkpoint(tmp_path / "full")).model.config.action_range is None
    assert cw_train(args + ["--modalities", "wrist,front"]) == 2
    assert "exactly one visual" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        model_config(("pointcloud", "tactile_rgb_right", FORCE), 6)
