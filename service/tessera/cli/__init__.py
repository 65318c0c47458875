"""The ``tessera`` command line: one argparse parser, one module per subcommand.

Adding a subcommand: create ``tessera/cli/NAME.py`` with::

    def register(subparsers: argparse._SubParsersAction) -> None:
        p = subparsers.add_parser("NAME", help="...", description="...")
        p.add_argument(...)
        p.set_defaults(func=run)

    def run(args: argparse.Namespace) -> int:  # the exit status
        ...

and append ``"NAME"`` to :data:`COMMANDS`.  A module may register several
subcommands (``tessera NAME`` builds the parser of module ``NAME`` alone, ``-`` read as
``_``, and falls back to every module when that one does not register ``NAME``).
Modules are imported when the parser is built; one that fails
to import does not break the others: its name (when the module name is the
command name) still appears and answers with the import error, exit status 1.

Exit statuses: 0 success, 1 failure while running (device, I/O, a command
that could not load), 2 invalid input (usage, an invalid scene, an unknown
format), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from .. import __version__

__all__ = [
    "COMMANDS",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "build_parser",
    "main",
]

COMMANDS: list[str] = [
    "render",
    "estimate",
    "validate",
    "examples",
    "schema",
    "submit",
    "status",
    "wait",
    "get",
    "cancel",
    "devices",
    "convert",
    "cs1230",
    "serve",
    "bench",
    "export",
    "bench_devices",
    "bench_http",
    "bench_cluster",
]
"""Modules of this package that register subcommands, in ``--help`` order."""

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _register_unavailable(
    subparsers: argparse._SubParsersAction, name: str, error: BaseException
) -> None:
    """A stand-in for a command whose module failed to import: it reports why when run."""
    reason = f"{type(error).__name__}: {error}"
    p = subparsers.add_parser(
        name, help=f"(unavailable: {reason})", add_help=False, prefix_chars="\0"
    )
    p.add_argument("rest", nargs=argparse.REMAINDER)

    def run(args: argparse.Namespace) -> int:
        print(f"tessera {name}: this command is unavailable: {reason}", file=sys.stderr)
        return EXIT_FAILURE

    p.set_defaults(func=run)


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The full parser, with every importable subcommand of ``commands`` (default COMMANDS)."""
    parser = argparse.ArgumentParser(
        prog="tessera",
        description="Tessera: a ray-tracing render service on OpenCL.",
    )
    parser.add_argument("--version", action="version", version=f"tessera {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if commands is None else commands:
        try:
            module = importlib.import_module(f"{__name__}.{name}")
            register = module.register
        except Exception as e:  # one broken command must not break the others
            _register_unavailable(subparsers, name, e)
            continue
        register(subparsers)
    return parser


def _module_of(argv: Sequence[str]) -> str | None:
    """The module of COMMANDS that registers the command ``argv`` starts with (a module
    ``bench_http`` registers ``bench-http``), or None (no command first: ``--help``,
    ``--version``, a typo)."""
    if not argv:
        return None
    name = argv[0].replace("-", "_")
    return name if name in COMMANDS and not argv[0].startswith("-") else None


_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _one_blas_thread() -> None:
    """Import NumPy with OpenBLAS on one thread, for a command that does no large linear
    algebra (``tessera render`` on the OpenCL engine: 4x4 matrices). OpenBLAS starts a
    thread per core at import, and they spin for a while: about 90 ms of CPU on two cores,
    a third of a warm render's process (docs/bench/cli-startup.md). A thread count the
    user set stands; the variable is removed again, so nothing this process starts
    inherits it."""
    if "numpy" in sys.modules or any(v in os.environ for v in _BLAS_THREAD_VARS):
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        import numpy  # noqa: F401
    except ImportError:
        pass
    finally:
        del os.environ["OPENBLAS_NUM_THREADS"]


def _knows(parser: argparse.ArgumentParser, command: str) -> bool:
    """Whether ``parser`` has the subcommand ``command``."""
    return any(
        isinstance(a, argparse._SubParsersAction) and command in a.choices for a in parser._actions
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line (``argv`` defaults to ``sys.argv[1:]``); returns the exit status.

    A command named first builds the parser of its own module alone: ``tessera render``
    does not import the server, the cluster or the benchmarks to register their flags
    (``tessera --help`` and anything not starting with a command build them all)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    module = _module_of(argv)
    if module == "render" and "--reference" not in argv:  # the NumPy renderer may use BLAS
        _one_blas_thread()
    parser = build_parser(None if module is None else [module])
    if module is not None and not _knows(parser, argv[0]):  # registered under another name
        parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("tessera: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. ``tessera schema | head``: stop quietly, as other tools do
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILURE
