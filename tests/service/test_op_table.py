"""The op table is the one list of ops: the protocol document describes exactly its ops,
session ops are exactly the ones the document marks `(session)`, every op refuses a field it
does not take, and each op's `body {...} -> {...}` line in the document names exactly the
request fields of the table and the reply fields a live server sends."""
from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from cw_client.shared.errors import InvalidArgument
from cw_server.service.config import ServerConfig
from cw_server.service.server import Server
from tests.live_server import free_port
from tests.service.wire import OFFSET, TASK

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


# --- body fields -------------------------------------------------------------------------

Fields = dict[str, bool]  # field -> whether the document marks it optional (`name?`)


def sections() -> dict[str, str]:
    """op -> the text of its section 5 entry (`### `publish`, `unpublish`` serves both)."""
    text = PROTOCOL.read_text()
    operations = text[text.index("## 5. Operations"):text.index("## 6. ")]
    found = {}
    for section in re.split(r"^### ", operations, flags=re.MULTILINE)[1:]:
        header, body = section.split("\n", 1)
        for name in re.findall(r"`([a-z_]+)`", header):
            found[name] = body
    return found


def top_level_fields(span: str) -> Fields:
    """The fields of a `{a, b?: type, c: {nested}}` code span, nested maps and lists skipped.
    An entry that is no field name (prose inside the braces) fails: the document's
    signatures must stay readable by a program."""
    assert span.startswith("{") and span.endswith("}"), span
    entries, depth, current = [], 0, ""
    for char in span[1:-1]:
        depth += (char in "{[(") - (char in "}])")
        if char == "," and depth == 0:
            entries.append(current)
            current = ""
        else:
            current += char
    entries += [current] if current.strip() else []
    fields = {}
    for entry in entries:
        entry = " ".join(entry.split())
        match = re.fullmatch(r"([a-z_][a-z0-9_]*)(\?)?(?:\s*:.*)?", entry)
        assert match, f"{entry!r} in {span!r} is not a field"
        fields[match[1]] = bool(match[2])
    return fields


def signatures() -> dict[str, tuple[Fields, Fields]]:
    """op -> (request fields, reply fields) of the first `body `{...}` -> `{...}`` of its section."""
    found = {}
    for name, body in sections().items():
        match = re.search(r"body `([^`]*)`[^`]*?->\s*`([^`]*)`", body)
        assert match, f"the section of {name} has no `body {{...}} -> {{...}}` line"
        found[name] = (top_level_fields(match[1]), top_level_fields(match[2]))
    return found


def test_the_document_names_each_ops_request_fields(table):
    documented = signatures()
    wrong = {}
    for name, entry in table.items():
        fields = documented[name][0]
        optional = {field for field, marked in fields.items() if marked}
        if set(fields) != entry.fields or optional & entry.required:
            wrong[name] = {"document": sorted(fields), "optional": sorted(optional), "table": sorted(entry.fields),
                           "required": sorted(entry.required)}
    assert not wrong, wrong


def check_reply(name: str, reply: dict, fields: Fields) -> list[str]:
    """What is wrong with REPLY against the documented FIELDS: a field sent but not
    documented, or one documented without `?` but not sent."""
    problems = [f"{name} sends {key!r}, which the document does not list" for key in sorted(set(reply) - set(fields))]
    return problems + [f"{name} lacks {key!r}" for key, marked in fields.items() if not marked and key not in reply]


@pytest.fixture(scope="module")
def played(client) -> tuple[dict[str, list[dict]], dict[str, list[dict]]]:
    """Reply bodies of every op but `submit` from the module's live server: practice ones by
    op, and a scored run's reset, step and close replies apart (the document describes those
    in prose). The run, one episode long, stands in for a checkpoint job in the job ops."""
    replies, scored = defaultdict(list), defaultdict(list)
    replies["hello"].append(client.hello())
    replies["list_tasks"].append(client.list_tasks())
    replies["task_spec"].append(client.task_spec(TASK))
    replies["benchmark_info"].append(client.benchmark_info())
    replies["ping"].append(client.ping())
    opened = client.open_session(TASK, OFFSET, 0, modalities=["pointcloud"])
    replies["open"].append(opened)
    replies["ping"].append(client.ping(opened["session"]))
    replies["reset"].append(client.reset(opened["session"]))
    replies["step"].append(client.step(opened["session"], np.zeros(6)))
    replies["close"].append(client.close_session(opened["session"]))
    began = client.upload_begin(10, "0" * 64)
    replies["upload_begin"].append(began)
    replies["upload_chunk"].append(client.upload_chunk(began["upload"], 0, b"x" * 5))
    replies["upload_abort"].append(client.upload_abort(began["upload"]))
    run = client.run_begin(TASK, ["pointcloud"], "fields", offsets=[OFFSET], pairs_per_offset=1)
    replies["run_begin"].append(run)
    scored["reset"].append(client.reset(run["session"]))
    while not scored["step"] or not scored["step"][-1]["done"]:
        scored["step"].append(client.step(run["session"], np.zeros(6)))
    scored["close"].append(client.close_session(run["session"]))
    job = run["job"]
    replies["job_status"].append(client.job_status(job))
    replies["job_result"].append(client.job_result(job))
    replies["publish"].append(client.publish(job))
    replies["results"].append(client.results())
    replies["unpublish"].append(client.unpublish(job))
    replies["cancel"].append(client.cancel(job))  # a finished job: its state, unchanged
    return replies, scored


def test_the_document_names_each_ops_reply_fields(table, played):
    replies, _ = played
    documented = signatures()
    assert set(table) - set(replies) == {"submit"}  # a checkpoint job's reply is {job, state} (job_ops.py)
    problems = [problem for name, bodies in replies.items() for body in bodies
                for problem in check_reply(name, body, documented[name][1])]
    assert not problems, problems


def test_a_scored_runs_replies_name_only_documented_fields(played):
    """reset, step and close of a scored run differ from practice; their sections say how,
    in prose: every field they send is named there."""
    _, scored = played
    named = {name: set(re.findall(r"`[^`]*`", body)) for name, body in sections().items()}
    words = {name: {word for span in spans for word in re.findall(r"[a-z_][a-z0-9_]*", span)}
             for name, spans in named.items()}
    missing = {f"{name}: {key}" for name, bodies in scored.items() for body in bodies for key in body
               if key not in words[name]}
    assert not missing, sorted(missing)
