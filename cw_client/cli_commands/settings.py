"""`cw settings`: the server address and keys a client would use here, resolved as every
client resolves them (options, then CW_SERVER / CW_KEY / CW_SERVER_KEY, then the config
file; cw_client/settings.py), and which config file that is. Offline: it connects to
nothing, so it answers "why does cw talk to that server?" before any timeout."""
from __future__ import annotations

import argparse

from cw_client.cli_commands.common import connection_arguments, fail
from cw_client.settings import config_path, load_settings, settings_text
from cw_client.shared.dispatch import Command


def _arguments(parser: argparse.ArgumentParser) -> None:
    connection_arguments(parser, defaults=False, timeout=False)


def _run(args: argparse.Namespace) -> int:
    try:
        settings = load_settings(server=args.server, key=args.key, server_key=args.server_key)
    except (OSError, ValueError) as error:
        return fail("INVALID_ARGUMENT", str(error))
    print(settings_text(settings, config_path()))
    return 0


COMMAND = Command("print the server address and keys the client would use, and the config file", _arguments, _run)
