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
    "hopperlab.acquisition.rigcli",
    "hopperlab.analysis.cli",
    "hopperlab.sim.cli",
    "hopperlab.audio.cli",
    "hopperlab.imaging.cli",
    "hopperlab.friction.cli",
]


def add_group(sub, name, help):
    """Add the command group ``hopperlab NAME``; returns the subparsers its commands go into.

    Every group takes one required COMMAND, so ``hopperlab NAME`` alone is a usage error
    (exit 2) that lists them (docs/decisions/0018-command-tree.md).
    """
    group = sub.add_parser(name, help=help, description=help[:1].upper() + help[1:] + ".")
    return group.add_subparsers(dest=f"{name}_command", metavar="COMMAND", required=True)


def add_alias(sub, old, parser):
    """Keep ``hopperlab OLD`` for one release as another name of the command ``parser``.

    The alias is built from ``parser`` itself (argparse ``parents``): the same options,
    defaults, function and so exit codes. It is not listed in ``--help`` (the top-level
    epilog names it); running it prints one deprecation line on stderr (:func:`main`).
    """
    new = parser.prog
    alias = sub.add_parser(old, parents=[parser], add_help=False, formatter_class=parser.formatter_class,
                           description=f"Deprecated name of '{new}' (removed in the next release). "
                                       f"{parser.description or ''}", epilog=parser.epilog)
    alias.set_defaults(replaced_by=new)
    return alias


class _Parser(argparse.ArgumentParser):
    """argparse with the project's error convention: a usage error is one line on stderr naming
    the command and where its help is, exit 2 (argparse prints the whole usage block)."""

    def error(self, message):
        self.exit(2, f"hopperlab: error: {self.prog}: {message} (see '{self.prog} --help')\n")


def build_parser():
    parser = _Parser(
        prog="hopperlab",
        description="Granular hopper clogging lab: acquisition, reduction, LAMMPS twin, analysis.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hopperlab {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    old = [f"  {name:<15} -> {p.get_default('replaced_by')}" for name, p in sub.choices.items()
           if p.get_default("replaced_by")]
    if old:
        parser.epilog = "\n".join(["old names, accepted for this release (each prints its new name):", *old])
    return parser




def main(argv=None):
    """Entry point of the ``hopperlab`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "replaced_by", None):
        print(f"hopperlab: warning: 'hopperlab {args.command}' is deprecated and goes in the next release; "
              f"use '{args.replaced_by}'", file=sys.stderr)
    try:
        from hopperlab.progress import default_interval_s

        default_interval_s()  # a bad $HOPPERLAB_PROGRESS_S is refused before any output is begun
        return int(args.func(args) or 0)
    except HopperlabError as exc:
        if args.debug:
            raise
        from hopperlab.sim.ranks import launched_rank

        if launched_rank() == 0:  # under mpirun every rank meets the same error: say it once
            print(f"hopperlab: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        from hopperlab.errors import Terminated

        if isinstance(exc, Terminated):
            print("hopperlab: terminated (SIGTERM); everything recorded is saved", file=sys.stderr)
            return 143
        print("hopperlab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
