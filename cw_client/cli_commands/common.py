"""What every server command shares: --server/--key/--server-key/--timeout before or after
the subcommand (defaults from the environment or a config file, settings.py), one Client,
and errors printed as `error: CODE: message` with exit status 2 instead of a traceback."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import zmq

from cw_client import __version__
from cw_client.client import Client
from cw_client.jobs import JobFailed
from cw_client.shared.dispatch import Command
from cw_client.shared.errors import ProtocolError

EXIT_ERROR = 2
PROBE_S = 3.0  # the first reply must come this soon, or nothing is listening at the address

Handler = Callable[[argparse.Namespace, Client], int]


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
    """For commands whose only options are the connection options."""


def fail(code: str, message: str) -> int:
    print(f"error: {code}: {message}", file=sys.stderr)
    return EXIT_ERROR


def connection_arguments(parser: argparse.ArgumentParser, *, defaults: bool, timeout: bool = True) -> None:
    """--server, --key, --server-key and (with TIMEOUT) --timeout, on the main parser
    (DEFAULTS true) and on every server command's (false), so that both `cw --server X
    tasks` and `cw tasks --server X` work: a subcommand's options default to
    argparse.SUPPRESS, which leaves the value the main parser read (or its default) in
    place unless given after the subcommand."""
    def default(value: object) -> object:
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--server", default=default(None),
                        help="server address (default: $CW_SERVER, the config file, tcp://127.0.0.1:5555)")
    parser.add_argument("--key", default=default(None),
                        help="your NAME.key_secret for CURVE (default: $CW_KEY, the config file)")
    parser.add_argument("--server-key", default=default(None),
                        help="the server's public key file or z85 text (default: $CW_SERVER_KEY, the config file)")
    if timeout:
        parser.add_argument("--timeout", type=positive_float, default=default(30.0),
                            help="seconds to wait for each reply before retrying (default 30)")


def server_command(help: str, add_arguments: Callable[[argparse.ArgumentParser], None], handler: Handler) -> Command:
    """A Command whose handler gets a connected Client (its settings resolved by `Client`
    itself: options, then the environment, then the config file); protocol, job and local
    input errors become one `error: CODE: message` line on stderr and exit status 2."""

    def setup(parser: argparse.ArgumentParser) -> None:
        add_arguments(parser)
        connection_arguments(parser, defaults=False)

    def run(args: argparse.Namespace) -> int:
        try:
            client = Client(args.server, timeout_s=args.timeout, name=f"cw/{__version__}", client_key=args.key,
                            server_key=args.server_key, probe_s=min(PROBE_S, args.timeout))
        except (OSError, ValueError) as error:  # a bad config file, a key file that is missing or holds no key
            return fail("INVALID_ARGUMENT", str(error))
        try:
            with client:
                return handler(args, client)
        except (ProtocolError, JobFailed) as error:
            return fail(error.code, str(error))
        except FileNotFoundError as error:  # a checkpoint that is not there
            return fail("NOT_FOUND", str(error))
        except zmq.ZMQError as error:
            return fail("INVALID_ARGUMENT", f"cannot connect to {client.address!r}: {error}")
        except (OSError, ValueError) as error:  # local input or output: an unreadable file, an unwritable --out
            return fail("INVALID_ARGUMENT", str(error))

    return Command(help, setup, run)
