#!/usr/bin/env bash
# Fail when the Python environment given ($1, a python executable) holds a package that
# requirements.lock does not pin at that version: the lock is stale (run scripts/lock.sh).
# Only on the platform the lock was made on; elsewhere the lock is a best effort (a note).
set -euo pipefail
cd "$(dirname "$0")/.."
python="$1"
here="$("$python" -c 'import platform, sys; print(sys.platform, platform.machine(), "cp%d%d" % sys.version_info[:2])')"
locked="$(sed -n 's/^# lock-platform: //p' requirements.lock)"
if [ "$here" != "$locked" ]; then
  echo "note: requirements.lock was made on $locked, this is $here: versions the lock lacks were resolved freely" >&2
  exit 0
fi
installed="$("$python" -m pip freeze --exclude-editable | sed -E 's/^(torch==[^+]+)\+.*/\1/')"
unlocked="$(grep -vxF -f <(grep -v '^#' requirements.lock) <<<"$installed" || true)"
if [ -n "$unlocked" ]; then
  echo "requirements.lock is stale; installed but not locked (run scripts/lock.sh):" >&2
  echo "$unlocked" >&2
  exit 1
fi
