"""Data flows one way: no stage imports a later one, and the thin client imports no server code.

sim -> tasks -> data -> model -> planning -> eval -> service; `cli` sits on top. The
shared helpers (paths, provenance) may be used by every stage, `env` (the Gymnasium face
of a task) and `gym_registration` (its Gymnasium ids) by every stage from data on.
`leaderboard` (reports from scored entries) sits between eval and service, and `viz`
(pictures of observations, importing no stage) just below it, for the leaderboard's videos
and the command line. `formats` (exports of collected datasets to other tools' layouts)
reads the data stage and sits just above it, beside `model`.

Inside the thin client there is one more wall (issue 26): the server borrows only
`cw_client.shared` (the wire codec and the vocabulary both sides must agree on), never the
client's command line or its conveniences, and `cw_client.shared` stands alone.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["sim", "tasks", "data", "model", "planning", "eval", "service", "cli"]
RANK = {**{stage: i for i, stage in enumerate(STAGES)}, "paths": -1, "provenance": -1, "env": 1.5,
        "gym_registration": 1.5, "formats": 2.5, "viz": 5.4, "leaderboard": 5.5}
# The client's Gymnasium faces: gymnasium where installed (optional in remote_env and spaces,
# required by gym_registration, whose ids are gymnasium's); tests/client/test_thin_client.py
# checks that everything else imports without it.
GYMNASIUM_FACES = {"cw_client/remote_env.py", "cw_client/spaces.py", "cw_client/gym_registration.py"}
# What the server may import from the thin client: the shared sub-package, and the package
# itself for `__version__` (the one version of the distribution; cw_client/__init__.py
# imports nothing, checked below, so importing it brings in no client code).
SHARED = "cw_client.shared"
# The one cw_server file that uses the public client as any user would, and the client
# modules it may import: `cw-server demo` scores the reference checkpoint end to end by
# driving its own server through `Client` and `jobs` (chunked upload, job queue, wait),
# exactly as a user's `cw submit` does; re-implementing that on the server side would
# demonstrate a path no user takes.
CLIENT_USERS = {
    "cw_server/cli/demo.py": {"cw_client.client", "cw_client.jobs", "cw_client.replies", "cw_client.settings"},
}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def is_module(name: str) -> bool:
    """NAME (dotted) is a module or package of this tree."""
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_project_modules(path: Path) -> set[str]:
    """The modules of this tree that PATH imports, by their full dotted names: `from cw_client
    import jobs` counts as cw_client.jobs, relative imports are resolved against PATH's package."""
    package = list(path.relative_to(ROOT).parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[:len(package) - node.level + 1] if node.level else [])
            module = ".".join(part for part in (base, node.module or "") if part)
            for alias in node.names:
                names.add(f"{module}.{alias.name}" if is_module(f"{module}.{alias.name}") else module)
    return {name for name in names if name.split(".")[0] in ("cw_client", "cw_server")}


def in_shared(module: str) -> bool:
    return module == SHARED or module.startswith(SHARED + ".")


def stage_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "cw_server" and len(parts) > 1 else None


def test_no_stage_imports_a_later_stage():
    violations = []
    for path in sorted((ROOT / "cw_server").rglob("*.py")):
        own = path.relative_to(ROOT / "cw_server").parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for module in imported_modules(path):
            target = stage_of(module)
            if target is not None and RANK[target] > RANK[own]:
                violations.append(f"{path.relative_to(ROOT)} ({own}) imports {module} ({target})")
    assert not violations, "\n".join(violations)


def test_the_thin_client_imports_no_server_code_and_no_heavy_dependency():
    heavy = ("cw_server", "torch", "pybullet", "open3d", "gymnasium")
    violations = [f"{path.relative_to(ROOT)} imports {module}"
                  for path in sorted((ROOT / "cw_client").rglob("*.py"))
                  for module in imported_modules(path) if module.split(".")[0] in heavy
                  and not (module.split(".")[0] == "gymnasium" and str(path.relative_to(ROOT)) in GYMNASIUM_FACES)]
    assert not violations, "\n".join(violations)


def test_the_server_loop_and_command_line_do_not_import_torch():
    """The socket loop validates and queues jobs; models load only in job and validator
    processes, so the long-running server stays small (127 MB instead of 306 MB) and starts fast."""
    import subprocess
    import sys

    code = ("import sys, cw_server.cli.main, cw_server.service.server; "
            "print(sorted(m for m in ('torch', 'safetensors') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "[]"


def test_the_server_borrows_only_the_shared_part_of_the_client():
    violations = []
    for path in sorted((ROOT / "cw_server").rglob("*.py")):
        relative = str(path.relative_to(ROOT))
        for module in sorted(imported_project_modules(path)):
            if (module.split(".")[0] == "cw_client" and module != "cw_client" and not in_shared(module)
                    and module not in CLIENT_USERS.get(relative, set())):
                violations.append(f"{relative} imports {module}")
    assert not violations, (f"the server may import only {SHARED} from the client (and the exceptions in "
                            "CLIENT_USERS):\n" + "\n".join(violations))
    for relative, allowed in CLIENT_USERS.items():  # an exception that is no longer used goes
        assert (ROOT / relative).is_file(), relative
        unused = allowed - imported_project_modules(ROOT / relative)
        assert not unused, f"{relative} no longer imports {sorted(unused)}: drop them from CLIENT_USERS"


def test_the_shared_part_of_the_client_stands_alone():
    shared = ROOT.joinpath(*SHARED.split("."))
    assert (shared / "__init__.py").is_file(), f"{SHARED} is missing"
    violations = [f"{path.relative_to(ROOT)} imports {module}"
                  for path in sorted(shared.rglob("*.py")) for module in sorted(imported_project_modules(path))
                  if not in_shared(module)]
    # Importing cw_client.shared runs cw_client/__init__.py first: it must bring nothing else in.
    violations += [f"cw_client/__init__.py imports {module}"
                   for module in sorted(imported_project_modules(ROOT / "cw_client" / "__init__.py"))]
    assert not violations, "\n".join(violations)
