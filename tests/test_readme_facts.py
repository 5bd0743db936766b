"""The README's facts that the tree can check: the lock's pin count, the Layout section
(every tracked folder and Python module named in the entry of the package that holds it,
and no entry for a folder that is not there) and the task table (the registry's ids,
categories, action sizes and the object each task randomises).

Prose drifts silently when a module is added or a lock regenerated; these fail instead."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from cw_server.tasks.registry import TASKS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PIN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._\-]*==\S+$")


def readme_section(title: str) -> str:
    """The text under `## TITLE`, up to the next `## ` heading."""
    text = README.read_text()
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:] if end < 0 else text[start:end]


def layout_entries() -> dict[str, str]:
    """The Layout block as {path: its text}: a line starting at column 0 opens an entry
    (its first word is the path), an indented line continues the one above."""
    block = re.search(r"```\n(.*?)```", readme_section("Layout"), re.S)
    assert block, "the Layout section has no code block"
    entries: dict[str, str] = {}
    path = None
    for line in block.group(1).splitlines():
        if line and not line[0].isspace():
            path, _, rest = line.partition(" ")
            assert path not in entries, f"Layout lists {path} twice"
            entries[path] = rest
        elif line.strip():
            assert path is not None, f"Layout starts with an indented line: {line!r}"
            entries[path] += " " + line.strip()
    return entries


def tracked_files() -> list[Path]:
    """The tree the README describes: what git tracks (not what other work left lying around)."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tree is what git tracks")
    listing = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    return [Path(name) for name in listing.stdout.splitlines() if (ROOT / name).exists()]


def entry_of(folder: Path) -> str:
    """The Layout entry that must describe what is in FOLDER: a cw_server subpackage's own
    (cw_server/eval/ also for eval/backends/), else its top-level package's."""
    parts = folder.parts
    if parts[0] == "cw_server" and len(parts) >= 2:
        return f"cw_server/{parts[1]}/"
    return f"{parts[0]}/"


def names(word: str, text: str) -> bool:
    return re.search(rf"(?<![\w/]){re.escape(word)}(?![\w])", text) is not None


def test_the_lock_count_is_the_number_of_pins_in_the_lock():
    stated = re.search(r"`requirements\.lock` pins[^(]*\((\d+)", README.read_text())
    assert stated, "the README no longer says how many packages requirements.lock pins"
    lines = (ROOT / "requirements.lock").read_text().splitlines()
    pins = [line for line in lines if PIN.match(line.strip())]
    assert len(pins) == len([line for line in lines if line.strip() and not line.startswith("#")])
    assert int(stated.group(1)) == len(pins)


def test_the_layout_has_an_entry_for_every_tracked_folder_and_none_for_a_missing_one():
    entries, files = layout_entries(), tracked_files()
    top = {f.parts[0] for f in files if len(f.parts) > 1 and not f.parts[0].startswith(".")}
    listed = {path.split("/")[0] for path in entries}
    assert listed == top, f"missing from Layout: {sorted(top - listed)}; not in the tree: {sorted(listed - top)}"
    packages = {f.parent for f in files if f.parts[0] == "cw_server" and len(f.parts) == 3}
    expected = {f"cw_server/{p.name}/" for p in packages}
    listed_packages = {path for path in entries if path.startswith("cw_server/") and path != "cw_server/"}
    assert listed_packages == expected, (f"missing: {sorted(expected - listed_packages)}; "
                                         f"not in the tree: {sorted(listed_packages - expected)}")


def test_the_layout_names_every_module_and_subfolder_where_it_lives():
    entries, files = layout_entries(), tracked_files()
    missing = []
    for file in files:
        if file.parts[0] not in ("cw_client", "cw_server"):
            continue
        folder = file.parent
        entry = entries.get(entry_of(folder), "")
        if len(folder.parts) > (2 if folder.parts[0] == "cw_server" else 1) and not names(f"{folder.name}/", entry):
            missing.append(f"{folder}/ in {entry_of(folder)}")
        if file.suffix == ".py" and file.stem != "__init__" and not names(file.stem, entry):
            missing.append(f"{file} in {entry_of(folder)}")
    assert not missing, "the Layout section does not name:\n" + "\n".join(sorted(set(missing)))


def test_every_page_under_docs_is_named_in_the_layout():
    entry = layout_entries()["docs/"]
    pages = [f for f in tracked_files() if f.parent == Path("docs") and f.suffix == ".md"]
    assert pages and all(names(page.name, entry) for page in pages), (pages, entry)


def test_the_task_table_is_the_registry():
    rows = re.findall(r"^\| `(\w+)` \| (\w+) \| (\d+)-D \| ([^|]+) \|", readme_section("Tasks"), re.M)
    assert [row[0] for row in rows] == list(TASKS), "the README's task ids (in order) are not the registry's"
    previous = None
    for task_id, category, action, randomisation in rows:
        spec = TASKS[task_id].spec
        assert (category, int(action)) == (spec.category, spec.action_dim), task_id
        # The thing randomised, by its first word ("same" repeats the row above): the
        # sorting tasks' object is the cube the simulation builds, in the table and in `cw tasks`.
        thing = previous if randomisation.startswith("same") else randomisation.split()[0]
        assert spec.randomisation.split()[0] == thing, (task_id, spec.randomisation, randomisation)
        previous = thing


def test_the_published_leaderboard_is_linked_and_has_no_broken_link():
    index = ROOT / "docs" / "leaderboard" / "index.html"
    assert "docs/leaderboard/index.html" in README.read_text() and index.exists()
    pages = [index, *sorted((index.parent / "tasks").glob("*.html"))]
    for page in pages:
        for target in re.findall(r'(?:href|src)="([^"#:]+)(?:#[^"]*)?"', page.read_text()):
            assert (page.parent / target).resolve().exists(), f"{page.relative_to(ROOT)} links a missing {target}"
    assert len(pages) > 1  # a page per task with entries
