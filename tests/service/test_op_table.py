"""The op table is the one list of ops: the protocol document describes exactly its ops,
session ops are exactly the ones the document marks `(session)`, and every op refuses a
field it does not take."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from cw_client.errors import InvalidArgument
from cw_server.service.config import ServerConfig
from cw_server.service.server import Server
from tests.live_server import free_port

PROTOCOL = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    server = Server(ServerConfig(bind=f"tcp://127.0.0.1:{free_port()}", state_dir=tmp_path_factory.mktemp("s")))
    try:
        yield server.op_table
    finally:
        server.shutdown()


def documented() -> dict[str, bool]:
    """op -> whether docs/protocol.md marks it as a session op."""
    ops = {}
    for header in re.findall(r"^### (.+)$", PROTOCOL.read_text(), flags=re.MULTILINE):
        names = re.findall(r"`([a-z_]+)`", header)
        for name in names:
            ops[name] = "(session)" in header
    return ops


def test_the_document_describes_exactly_the_table(table):
    assert {name: entry.session for name, entry in table.items()} == documented()


def test_every_op_refuses_an_unknown_field_and_names_its_own(table):
    for name, entry in table.items():
        with pytest.raises(InvalidArgument, match="does not take") as error:
            entry.check_body(name, {"no_such_field": 1})
        assert str(sorted(entry.fields)) in str(error.value)
        if entry.required:
            with pytest.raises(InvalidArgument, match="needs"):
                entry.check_body(name, {})
