"""What the client and the server share, and the only part of `cw_client` the server imports.

Named for that rule, not for one kind of content: beside the wire itself (`protocol`, the
codec, and `errors`, its typed error codes) it holds the vocabulary both sides must spell
the same way, written once here so that they cannot drift apart: observation keys and the
action spec (`modalities`), submission kinds and splits (`vocabulary`), the metrics and
their intervals (`metrics`, `intervals`), the one ranking (`leaderboard`), the canonical
checkpoint archive and its sha256 (`checkpoint_archive`), how progress reads (`progress`),
the conventions of both command lines (`arguments`, `dispatch`) and the file writes both
sides trust (`atomic`, `jsonfile`). ("wire" would undersell it: an atomic write or an
argparse convention never crosses the socket.)

It stands alone: nothing here imports the rest of `cw_client` (the client, its settings,
keys, jobs, the `cw` command line), so the server never loads the client's conveniences.
tests/test_layering.py enforces both walls.
"""
