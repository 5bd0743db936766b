"""One convention across `cw` and `cw-server` (cw_client/shared/arguments.py): the
checkpoint is positional everywhere with `--checkpoint` kept, `--task`/`--tasks` are one option
where a command takes several tasks, training is `cw-server train` (with `cw-train` kept), and
comma-separated integers have one parser."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from cw_client import __version__
from cw_client import cli as cw
from cw_client.shared.arguments import int_list
from cw_client.shared.dispatch import build_parser
from cw_server.cli import main as cw_server
from cw_server.cli import train
from cw_server.paths import REFERENCE_CHECKPOINT

ROOT = Path(__file__).resolve().parents[1]
CW_SERVER = build_parser("cw-server", "test", __version__, cw_server.COMMANDS)
CW = build_parser("cw", "test", __version__, cw.COMMANDS)
# Each command that reads a checkpoint, with the other options it requires.
CHECKPOINT_COMMANDS = [
    (CW_SERVER, ["evaluate", "--task", "insertion_usb"]),
    (CW_SERVER, ["validate"]),
    (CW_SERVER, ["prediction-error", "--data", "held.zarr"]),
    (CW_SERVER, ["export-onnx", "--out", "model.tar"]),
    (CW_SERVER, ["demo"]),
    (CW, ["submit", "--task", "insertion_usb"]),
]


def parse(parser: argparse.ArgumentParser, argv: list[str]) -> dict:
    return {key: value for key, value in vars(parser.parse_args(argv)).items() if key != "run"}


@pytest.mark.parametrize("parser, argv", CHECKPOINT_COMMANDS, ids=[argv[0] for _, argv in CHECKPOINT_COMMANDS])
def test_the_checkpoint_is_positional_and_the_former_option_means_the_same(parser, argv):
    positional = parse(parser, [*argv, "ckpt"])
    assert positional["checkpoint"] == Path("ckpt")
    assert parse(parser, [argv[0], "ckpt", *argv[1:]]) == positional  # before or after the options
    assert parse(parser, [*argv, "--checkpoint", "ckpt"]) == positional
    assert parse(parser, [argv[0], "--checkpoint", "ckpt", *argv[1:]]) == positional
    with pytest.raises(SystemExit):
        parser.parse_args([*argv, "ckpt", "--checkpoint", "other"])  # one checkpoint, given once


@pytest.mark.parametrize("parser, argv", [c for c in CHECKPOINT_COMMANDS if c[1][0] != "demo"],
                         ids=[argv[0] for _, argv in CHECKPOINT_COMMANDS if argv[0] != "demo"])
def test_a_command_that_needs_a_checkpoint_refuses_to_run_without_one(parser, argv, capsys):
    with pytest.raises(SystemExit):
        parser.parse_args(argv)
    assert "CHECKPOINT" in capsys.readouterr().err


def test_the_demo_defaults_to_the_bundled_reference():
    assert parse(CW_SERVER, ["demo"])["checkpoint"] == REFERENCE_CHECKPOINT


def test_pairs_reads_task_and_tasks_alike():
    tasks = parse(CW_SERVER, ["pairs", "build", "--tasks", "insertion_usb,screwing_nut"])
    assert tasks["tasks"] == "insertion_usb,screwing_nut"
    assert parse(CW_SERVER, ["pairs", "build", "--task", "insertion_usb,screwing_nut"]) == tasks
    assert parse(CW_SERVER, ["pairs", "build"])["tasks"] == "all"


def test_one_parser_reads_every_comma_separated_integer_option():
    assert int_list("12, 24,") == [12, 24]
    with pytest.raises(argparse.ArgumentTypeError, match="comma-separated integers"):
        int_list("12;24")
    assert parse(CW_SERVER, ["evaluate", "c", "--task", "t", "--offsets", "12,36", "--seeds", "0,2"])["seeds"] == [0, 2]
    assert parse(CW, ["submit", "c", "--task", "t", "--offsets", "12,36"])["offsets"] == [12, 36]
    assert parse(CW, ["play", "--task", "t", "--policy", "zero", "--offsets", "48"])["offsets"] == [48]
    trained = parse(CW_SERVER, ["train", "--data", "d", "--modalities", "m", "--out", "o", "--cnn-widths", "8,16"])
    assert trained["cnn_widths"] == [8, 16]
    with pytest.raises(SystemExit):
        CW_SERVER.parse_args(["evaluate", "c", "--task", "t", "--offsets", "12,x"])


def test_cw_server_train_is_cw_train(tmp_path, capsys):
    argv = ["--data", str(tmp_path / "missing.zarr"), "--modalities", "pointcloud", "--out", str(tmp_path / "run"),
            "--steps", "3", "--pointnet-widths", "8,16"]
    standalone = argparse.ArgumentParser(prog="cw-train")
    train.add_arguments(standalone)
    expected = {**vars(standalone.parse_args(argv)), "program": "cw-server train", "command": "train"}
    assert parse(CW_SERVER, ["train", *argv]) == expected
    assert cw_server.main(["train", *argv]) == 2  # no such dataset: one line naming the program
    assert capsys.readouterr().err.startswith("cw-server train: ")
    assert train.main(argv) == 2
    assert capsys.readouterr().err.startswith("cw-train: ")



def test_a_demonstration_partition_is_named_so_and_the_former_split_option_means_the_same():
    argv = ["collect", "--task", "insertion_usb", "--out", "demos"]
    assert parse(CW_SERVER, argv)["partition"] == "train"
    assert parse(CW_SERVER, [*argv, "--split", "heldout"]) == parse(CW_SERVER, [*argv, "--partition", "heldout"])

def test_the_readme_names_the_one_convention():
    readme = (ROOT / "README.md").read_text()
    for spelling in ("cw-server evaluate CHECKPOINT", "cw-server export-onnx CHECKPOINT", "cw submit CHECKPOINT",
                     "cw-server train --data", "`--checkpoint C` still works", "`--task` and `--tasks`"):
        assert spelling in readme, spelling
