#!/usr/bin/env bash
# Install what the C client (cw_client/c) and its tests need: a C compiler, make,
# pkg-config, libzmq3-dev and libmsgpack-dev (msgpack-c). Quiet and idempotent: installs
# with apt-get only the Debian packages that are missing, and only when running as root.
set -euo pipefail
packages=(gcc make pkg-config libzmq3-dev libmsgpack-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
[ "${#missing[@]}" -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
  # not fatal here: tests/c_client then fails with the same advice (or skips with CW_SKIP_C_CLIENT=1)
  echo "c_client_deps: missing ${missing[*]}; install them as root with apt-get" >&2
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
