"""`cw-server validate`: the server's submission checks, locally, with one verdict line and
exit status 0 (accepted) or 1 (refused, and why: the reason `submit` would give)."""
from __future__ import annotations

import hashlib

import pytest

from cw_client.shared.checkpoint_archive import canonical_tar, folder_members
from cw_server.cli.main import main
from cw_server.service.config import ServerConfig
from cw_server.tasks.registry import TASKS
from tests.client.test_cli import REFERENCE, TASK
from tests.model import onnx_graphs


def validate(capsys, *args: str) -> tuple[int, list[str]]:
    code = main(["validate", *map(str, args)])
    return code, capsys.readouterr().out.splitlines()


def test_the_reference_folder_is_accepted_with_the_sha256_the_server_reports(capsys, tmp_path):
    code, lines = validate(capsys, REFERENCE)
    assert code == 0, lines
    digest = hashlib.sha256(canonical_tar(folder_members(REFERENCE))).hexdigest()  # what `cw submit` uploads
    assert f"{'sha256':<19} {digest}" in lines and f"{'task':<19} {TASK}" in lines
    assert lines[-1] == f"valid: a server with the default configuration accepts it for {TASK} at float32"
    archive = tmp_path / "reference.tar"
    archive.write_bytes(canonical_tar(folder_members(REFERENCE)))
    code, from_archive = validate(capsys, archive, "--task", TASK, "--rollout-precision", "int8")
    assert code == 0 and f"{'sha256':<19} {digest}" in from_archive and from_archive[-1].endswith(f"{TASK} at int8")


def test_a_model_for_another_task_is_refused_as_submit_refuses_it(capsys):
    other = next(task for task in sorted(TASKS) if task != TASK)
    code, lines = validate(capsys, REFERENCE, "--task", other)
    assert code == 1 and lines[-1] == f"refused: the checkpoint was trained for task {TASK!r}, not {other!r}"


def test_a_crafted_onnx_graph_is_refused_with_the_check_that_caught_it(capsys, tmp_path):
    made = onnx_graphs.encoder()
    made.opset_import.append(onnx_graphs.helper.make_opsetid("com.microsoft", 1))
    graphs = {"encoder.onnx": made, "predictor.onnx": onnx_graphs.predictor()}
    path = onnx_graphs.archive(tmp_path / "custom.tar", graphs)
    code, lines = validate(capsys, path)
    assert code == 1 and lines[-1].startswith("refused: CustomOperator: encoder.onnx imports the custom domain")


def test_an_onnx_model_is_refused_a_rollout_precision_it_cannot_plan_at(capsys, tmp_path):
    path = onnx_graphs.archive(tmp_path / "valid.tar")
    code, lines = validate(capsys, path)
    assert code == 0 and lines[-1].endswith("at float32") and f"{'rollout precisions':<19} float32" in lines
    code, lines = validate(capsys, path, "--rollout-precision", "bfloat16")
    assert code == 1 and lines[-1] == "refused: this checkpoint plans at rollout precision ['float32'], not 'bfloat16'"


@pytest.mark.parametrize("make, reason", [
    (lambda tmp_path: tmp_path / "nothing", "refused: no checkpoint folder at "),
    (lambda tmp_path: tmp_path, "refused: checkpoint folder "),
])
def test_what_is_not_a_checkpoint_is_refused(capsys, tmp_path, make, reason):
    code, lines = validate(capsys, make(tmp_path))
    assert code == 1 and lines[-1].startswith(reason)


def test_a_pickle_in_place_of_the_weights_is_refused_unopened(capsys, tmp_path):
    import pickle
    import shutil

    shutil.copy(REFERENCE / "config.json", tmp_path / "config.json")
    (tmp_path / "model.safetensors").write_bytes(pickle.dumps({"weights": [1.0]}))
    code, lines = validate(capsys, tmp_path)
    assert code == 1 and lines[-1].startswith("refused: UnsafeCheckpoint: model.safetensors is a pickle")


def test_an_archive_above_the_default_upload_limit_is_refused_before_any_check(capsys, tmp_path):
    path = tmp_path / "huge.tar"
    with open(path, "wb") as f:
        f.truncate(ServerConfig().max_upload_bytes + 1)  # sparse: no disk space used
    code, lines = validate(capsys, path)
    assert code == 1 and lines[-1].startswith(f"refused: the upload of {ServerConfig().max_upload_bytes + 1} bytes")
