"""docs/own_world_model.md's data and local-scoring sections do what they say: its collect
command (run at 2 episodes) writes a dataset that its zarr 3 snippet reads without a
warning, printing the keys it promises and slicing the same episodes and state fields as
the project's own readers, and its `cw-server` commands parse as written."""
from __future__ import annotations

import contextlib
import io
import re
import shlex
import warnings
from pathlib import Path

import numpy as np

from cw_client import __version__
from cw_client.shared.dispatch import build_parser
from cw_server.cli import main as cw_server
from cw_server.data.dataset import load_dataset
from cw_server.env import make_env
from cw_server.sim.state import SimState

DOC = (Path(__file__).resolve().parents[2] / "docs" / "own_world_model.md").read_text()
DOC_PATH = 'Path("data/usb.zarr")'


def section(title: str) -> str:
    start = DOC.index(f"## {title}\n")
    end = DOC.find("\n## ", start + 1)
    return DOC[start:end]


def commands(text: str) -> list[list[str]]:
    """The `cw-server ...` lines of TEXT's bash blocks, as argument lists without the program."""
    lines = [line for block in re.findall(r"```bash\n(.*?)```", text, re.S) for line in block.splitlines()]
    return [shlex.split(line)[1:] for line in lines if line.startswith("cw-server ")]


def test_the_collect_command_writes_what_the_zarr_snippet_reads(tmp_path):
    data = section("The training data")
    (collect,) = commands(data)
    out = tmp_path / "usb.zarr"
    argv = [*collect]
    argv[argv.index("--episodes") + 1] = "2"
    argv[argv.index("--out") + 1] = str(out)
    assert cw_server.main(argv) == 0

    code = re.search(r"```python\n(.*?)```", data, re.S)
    assert code and DOC_PATH in code.group(1)
    promised = re.search(r"print\(.*\)\s+# (.*)\n", code.group(1))
    assert promised
    printed, names = io.StringIO(), {"__name__": "own_world_model_doc"}
    with warnings.catch_warnings(), contextlib.redirect_stdout(printed):
        warnings.simplefilter("error")  # the snippet reads without zarr's warnings
        exec(compile(code.group(1).replace(DOC_PATH, f"Path({str(out)!r})"), "own_world_model.md", "exec"), names)
    assert printed.getvalue().strip() == promised.group(1)

    dataset = load_dataset(out)
    assert len(dataset) == 2
    np.testing.assert_array_equal(names["ends"], dataset.episode_ends)
    last = dataset.episode(-1)  # the loop leaves the last episode's arrays behind
    np.testing.assert_array_equal(names["actions"], last["action"])
    np.testing.assert_array_equal(names["forces"], last["tactile_force_field_right"])
    env = make_env(argv[argv.index("--task") + 1])
    try:
        env.reset(seed=0)
        template = env.get_state()
    finally:
        env.close()
    expected = np.stack([SimState.from_vector(vector, template).ee_pose for vector in last["state"]])
    np.testing.assert_array_equal(names["ee_pose"], expected)


def test_the_local_scoring_commands_parse_as_written():
    parser = build_parser("cw-server", "test", __version__, cw_server.COMMANDS)
    written = commands(section("Check and score it locally first"))
    assert [argv[0] for argv in written] == ["validate", "evaluate"]
    for argv in written:
        args = parser.parse_args(argv)
        assert args.checkpoint == Path("my_model.tar") and args.task == "insertion_usb", argv
