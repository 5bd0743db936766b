"""The `cw` subcommands that talk to a server, one module each (see cw_client/cli.py)."""
