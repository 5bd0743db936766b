#!/usr/bin/env bash
# Install the Debian packages the tests need beyond Python: for the C client (cw_client/c) a
# C compiler, make, pkg-config, libzmq3-dev and libmsgpack-dev (msgpack-c); for the leaderboard
# site's browser test, chromium (headless). Quiet and idempotent: installs with apt-get only the
# packages that are missing, and only when running as root.
set -euo pipefail
packages=(gcc make pkg-config libzmq3-dev libmsgpack-dev chromium)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
[ "${#missing[@]}" -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  # not fatal here: tests/c_client then fails with the same advice (or skips with
  # CW_SKIP_C_CLIENT=1), and the browser test skips with a message
  echo "system_deps: missing ${missing[*]}; install them as root with apt-get" >&2
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
