"""What every server command shares: --server/--key/--server-key/--timeout (defaults from
the environment or a config file, settings.py), one Client, and errors printed as
`error: CODE: message` with exit status 2 instead of a traceback."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import zmq

from cw_client import __version__
from cw_client.cli_commands.dispatch import Command
from cw_client.client import Client
from cw_client.errors import ProtocolError
from cw_client.jobs import JobFailed
from cw_client.settings import load_settings

EXIT_ERROR = 2
PROBE_S = 3.0  # the first reply must come this soon, or nothing is listening at the address

Handler = Callable[[argparse.Namespace, Client], int]


def int_list(text: str) -> list[int]:
    """'12,24' -> [12, 24] (an argparse type)."""
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def no_arguments(parser: argparse.ArgumentParser) -> None:
    """For commands whose only options are --server and --timeout."""


def fail(code: str, message: str) -> int:
    print(f"error: {code}: {message}", file=sys.stderr)
    return EXIT_ERROR


def server_command(help: str, add_arguments: Callable[[argparse.ArgumentParser], None], handler: Handler) -> Command:
    """A Command whose handler gets a connected Client; protocol, job and local input errors
    become one `error: CODE: message` line on stderr and exit status 2."""

    def setup(parser: argparse.ArgumentParser) -> None:
        add_arguments(parser)
        parser.add_argument("--server", default=None,
                            help="server address (default: $CW_SERVER, the config file, tcp://127.0.0.1:5555)")
        parser.add_argument("--key", default=None, help="your NAME.key_secret for CURVE (default: $CW_KEY)")
        parser.add_argument("--server-key", default=None,
                            help="the server's public key file or z85 text (default: $CW_SERVER_KEY)")
        parser.add_argument("--timeout", type=positive_float, default=30.0,
                            help="seconds to wait for each reply before retrying (default 30)")

    def run(args: argparse.Namespace) -> int:
        try:
            settings = load_settings(server=args.server, key=args.key, server_key=args.server_key)
        except (OSError, ValueError) as error:
            return fail("INVALID_ARGUMENT", str(error))
        args.server = settings.server
        try:
            with Client(settings.server, timeout_s=args.timeout, name=f"cw/{__version__}", client_key=settings.key,
                        server_key=settings.server_key, probe_s=min(PROBE_S, args.timeout)) as client:
                return handler(args, client)
        except (ProtocolError, JobFailed) as error:
            return fail(error.code, str(error))
        except FileNotFoundError as error:
            return fail("NOT_FOUND", str(error))
        except zmq.ZMQError as error:
            return fail("INVALID_ARGUMENT", f"cannot connect to {args.server!r}: {error}")
        except ValueError as error:  # a key file that holds no key
            return fail("INVALID_ARGUMENT", str(error))

    return Command(help, setup, run)
