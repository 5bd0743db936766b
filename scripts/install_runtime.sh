#!/usr/bin/env bash
# Install the server runtime (the client and the `server`, `onnx` and `report` extras, no test tools) into the Python
# environment of PYTHON, every package pinned by requirements.lock. Two steps, so that
# docker/Dockerfile can cache the dependencies in a layer of their own:
#   bash scripts/install_runtime.sh PYTHON deps     the dependencies, read from setup.cfg
#   bash scripts/install_runtime.sh PYTHON WHEEL    the built wheel itself, then `pip check`
# scripts/wheel_smoke.sh runs both in CI: the image's install is the tested one.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
python="$1"
what="$2"
if [ "$what" = deps ]; then
  "$python" -m pip install --quiet -c "$root/requirements.lock" \
    -r <("$python" "$root/scripts/server_requirements.py" "$root/setup.cfg")
else
  "$python" -m pip install --quiet -c "$root/requirements.lock" "$what[server,onnx,report]"
  "$python" -m pip check
fi
