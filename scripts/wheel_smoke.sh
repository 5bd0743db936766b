#!/usr/bin/env bash
# The installed package must work on its own: build the wheel, check it carries every tracked
# asset, install it (server extra, pinned by requirements.lock, with scripts/install_runtime.sh as
# docker/Dockerfile's runtime stage does) into a fresh virtualenv outside the checkout, and from a
# directory outside the checkout run `cw-server tasks`, a make_env step, the Gymnasium ids and a
# one-pair evaluation of the bundled reference checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
checkout="$(pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
start=$SECONDS

python3 -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" .
wheel="$(echo "$work"/dist/contactworld_pybullet-*.whl)"
echo "built $(basename "$wheel") ($(du -h "$wheel" | cut -f1)) in $((SECONDS - start)) s"

# Every asset git tracks must be in the wheel as cw_assets/... (a listing, not a guess).
git ls-files assets | python3 -c '
import sys, zipfile
tracked = {"cw_assets/" + line.strip().removeprefix("assets/") for line in sys.stdin}
packed = set(zipfile.ZipFile(sys.argv[1]).namelist())
missing = sorted(tracked - packed)
if missing:
    sys.exit("the wheel lacks assets: " + ", ".join(missing))
print(f"wheel carries all {len(tracked)} tracked asset files")
' "$wheel"

# ... and exactly the tracked modules: a stale build/ folder from an earlier layout would add old
# modules that the checkout no longer has (setuptools packs build/lib without cleaning it).
git ls-files 'cw_client/*.py' 'cw_server/*.py' | python3 -c '
import sys, zipfile
tracked = {line.strip() for line in sys.stdin}
packed = {n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.endswith(".py") and n.split("/")[0] in ("cw_client", "cw_server")}
if packed != tracked:
    sys.exit(f"the wheel packs modules git does not track: {sorted(packed - tracked)} and lacks {sorted(tracked - packed)}"
             " (a stale build/ folder? rm -rf build)")
print(f"wheel carries exactly the {len(tracked)} tracked modules")
' "$wheel"

python3 -m venv "$work/venv"
bash scripts/install_runtime.sh "$work/venv/bin/python" deps
bash scripts/install_runtime.sh "$work/venv/bin/python" "$wheel"
echo "installed into a fresh virtualenv in $((SECONDS - start)) s"

cd "$work"  # nothing from the checkout is importable from here
bin="$work/venv/bin"
"$bin/python" - "$checkout" <<'PY'
import sys
from pathlib import Path

import cw_server
from cw_server.paths import ASSETS_DIR

checkout = Path(sys.argv[1]).resolve()
for name, where in (("cw_server", Path(cw_server.__file__)), ("assets", ASSETS_DIR)):
    if checkout in where.resolve().parents:
        sys.exit(f"{name} resolved into the checkout ({where}), not the installed wheel")
print("cw_server and its assets come from", ASSETS_DIR.parent)
PY

"$bin/cw-server" tasks
"$bin/cw-server" tasks --json | "$bin/python" -c '
import json, sys
rows = json.load(sys.stdin)
empty = [r["task"] for r in rows if r["pairs_per_offset"] is None or r["episode_length_range"] is None]
if empty:
    sys.exit(f"cw-server tasks has no benchmark facts for {empty}")
print(f"cw-server tasks: benchmark facts for all {len(rows)} tasks")
'

"$bin/python" -c '
import numpy as np
from cw_client.shared.modalities import ALL_MODALITIES
from cw_server.env import make_env
env = make_env("insertion_usb", ALL_MODALITIES, seed=0)  # every asset: URDF, meshes, Taxim table
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
env.close()
print("make_env: insertion_usb reset and stepped; observations", sorted(obs))
'

"$bin/python" -c '
import gymnasium
import numpy as np
env = gymnasium.make("cw_server:ContactWorld/screwing_bulb-v0")  # the installed package registers its ids
env.reset(seed=0)
env.step(np.zeros(env.action_space.shape, np.float32))
env.close()
remote = gymnasium.make("cw_client.gym_registration:ContactWorldRemote/screwing_bulb-v0",
                        address="tcp://127.0.0.1:9", disable_env_checker=True)  # constructing sends nothing
remote.close()
ids = sorted(i for i in gymnasium.registry if i.startswith(("ContactWorld/", "ContactWorldRemote/")))
assert len(ids) == 24, ids
print(f"gymnasium.make: {len(ids)} ContactWorld ids; screwing_bulb made, reset and stepped")
'

checkpoint="$("$bin/python" -c 'from cw_server.paths import REFERENCE_CHECKPOINT; print(REFERENCE_CHECKPOINT)')"
"$bin/cw-server" evaluate "$checkpoint" --task insertion_usb --pairs-per-offset 1 --offsets 12 \
  --envs 1 --threads 1 --out "$work/evaluation"
test -s "$work/evaluation/metrics_summary.json"

# A broken install says what is missing (one line, exit 2) instead of printing "-" everywhere.
manifest="$("$bin/python" -c 'from cw_server.data.pairs import MANIFEST_PATH; print(MANIFEST_PATH)')"
rm "$manifest"
if "$bin/cw-server" tasks > /dev/null 2> "$work/tasks.err"; then
  echo "cw-server tasks succeeded without its benchmark manifest" >&2
  exit 1
fi
grep -q "no benchmark manifest at $manifest" "$work/tasks.err"
echo "without its manifest: $(tail -n 1 "$work/tasks.err")"
echo "wheel smoke passed in $((SECONDS - start)) s"
