"""The ``hopperlab`` command line (DESIGN §4).

Each subcommand lives in a module of its job package that exposes
``register(subparsers)``; the parser it adds sets ``func(args) -> int``.
Command modules import heavy libraries (LAMMPS, OpenCV, sounddevice) only inside
their functions, so ``hopperlab --help`` stays fast.

User errors (:class:`hopperlab.errors.HopperlabError`) become one line on stderr
and exit code 2; ``--debug`` shows the traceback instead.
"""

import argparse
import importlib
import sys

from hopperlab import __version__
from hopperlab.errors import HopperlabError

# Order is the order shown in --help.
COMMAND_MODULES = [
    "hopperlab.demo",
    "hopperlab.acquisition.cli",
    "hopperlab.analysis.cli",
    "hopperlab.sim.cli",
    "hopperlab.audio.cli",
    "hopperlab.imaging.cli",
    "hopperlab.friction.cli",
    "hopperlab.acquisition.rigcli",
    "hopperlab.acquisition.setupcli",
]


def build_parser():
    parser = argparse.ArgumentParser(
        prog="hopperlab",
        description="Granular hopper clogging lab: acquisition, reduction, LAMMPS twin, analysis.",
    )
    parser.add_argument("--version", action="version", version=f"hopperlab {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser




def main(argv=None):
    """Entry point of the ``hopperlab`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HopperlabError as exc:
        if args.debug:
            raise
        from hopperlab.sim.ranks import launched_rank

        if launched_rank() == 0:  # under mpirun every rank meets the same error: say it once
            print(f"hopperlab: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("hopperlab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
