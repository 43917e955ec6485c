"""What every kestrel command line shares: one-line errors and exit codes.

Contract: exit 0 on success; exit 2 on bad usage or bad input with a one-line
reason on stderr; never a traceback for bad input. Library code raises :class:`InputError`
(or a subclass such as :class:`kestrel.can.BusConfigError`) with a message that names the file
and line where it can; :func:`run_main` turns it into that one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence

EXIT_OK = 0
EXIT_USAGE = 2


class InputError(ValueError):
    """Bad user input (file, value, model); ``str(exc)`` is the one-line reason."""


EXPECTED_ERRORS: tuple[type[BaseException], ...] = (
    InputError, FileNotFoundError, IsADirectoryError, PermissionError)
"""Errors :func:`run_main` reports as one line with exit 2 (bad input, not a bug)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse parser whose usage errors are one line and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def run_main(
    build_parser: Callable[[], argparse.ArgumentParser],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse ``argv``, call ``args.func(args)`` and map expected errors to exit 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(
        level=logging.DEBUG if getattr(args, "verbose", False) else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        rc = args.func(args)
    except EXPECTED_ERRORS as exc:
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else (
            f"{exc.filename}: {exc.strerror}"
        )
        sys.stderr.write(f"{parser.prog}: error: {msg}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write(f"{parser.prog}: interrupted\n")
        return 130
    return EXIT_OK if rc is None else int(rc)


def common_options() -> argparse.ArgumentParser:
    """Parent parser with ``--quiet`` and ``--verbose`` for every sub-command."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars or chatter")
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")
    return p


def build_dispatcher(prog: str, description: str, modules: Sequence[str]) -> OneLineParser:
    """A parser whose sub-commands are registered by ``register(subparsers)`` in ``modules``."""
    parser = OneLineParser(prog=prog, description=description)
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=OneLineParser)
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser
