"""Command line: ``jaxuvms <command>`` or ``python -m jaxuvms <command>``.

One module per command (``simulate``, ``reproduce``, ``sweep``, ``tune``; the hardware
commands in ``jaxuvms.hardware.cli`` and ``jaxuvms.hardware.emulate``): each registers its
options, checks them before any work, calls its study, its report, and prints. Argument types
are ``jaxuvms.argtypes``'s.
"""

from __future__ import annotations

import argparse
import sys

from jaxuvms.argtypes import UsageError
from jaxuvms.cli import compile_cache, python_gc, xla_cpu
from jaxuvms.studies import progress


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxuvms`` parser with every command registered."""
    from jaxuvms.cli.identify import add_identify_parser
    from jaxuvms.cli.reproduce import add_reproduce_parser
    from jaxuvms.cli.simulate import add_simulate_parser
    from jaxuvms.cli.sweep import add_sweep_parser
    from jaxuvms.cli.tune import add_tune_parser
    from jaxuvms.hardware.cli import add_hardware_parser
    from jaxuvms.hardware.emulate import add_emulate_parser

    parser = argparse.ArgumentParser(prog="jaxuvms", description=__doc__.split("\n")[0])
    parser.add_argument("--compile-cache", metavar="DIR|off", default=None,
                        help="folder of JAX's persistent compilation cache, or 'off' (default: "
                             "$JAXUVMS_COMPILE_CACHE, else ~/.cache/jaxuvms/xla)")
    # no option may start with --xla: JAX hashes such command-line arguments into its
    # compilation-cache keys, so `--xla-... X` would miss every entry the default wrote
    parser.add_argument("--loops", choices=xla_cpu.MODES, default=None,
                        help="one-kernel: XLA:CPU compiles each rollout's loop as one kernel "
                             "(one trajectory ~12-16x faster than xla-default, XLA's own "
                             "setting; jaxuvms/cli/xla_cpu.py; default: $JAXUVMS_XLA_LOOPS, "
                             "else one-kernel)")
    parser.add_argument("--progress", choices=progress.MODES, default=None,
                        help="how long phases (compilation included) show their progress: a "
                             "bar with ETA on a terminal (needs tqdm: the 'progress' extra), "
                             "log lines, or nothing (default: $JAXUVMS_PROGRESS, else auto: "
                             "a bar on a terminal, log lines otherwise)")
    sub = parser.add_subparsers(dest="command", required=True)
    add_reproduce_parser(sub)
    add_simulate_parser(sub)
    add_emulate_parser(sub)
    add_hardware_parser(sub)
    add_tune_parser(sub)
    add_sweep_parser(sub)
    add_identify_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if xla_cpu.resolve(args.loops) == "one-kernel":
            xla_cpu.enable()  # before anything computes: XLA reads it when JAX starts
    except ValueError as exc:
        parser.error(str(exc))
    compile_cache.enable(compile_cache.resolve(args.compile_cache))
    try:
        progress.set_mode(args.progress)
        progress.resolved_mode()  # a bad $JAXUVMS_PROGRESS is refused before any work
    except ValueError as exc:
        parser.error(str(exc))
    try:
        with python_gc.relaxed():  # tracing collected less often (python_gc)
            return args.func(args)
    except UsageError as exc:  # a bad value found after parsing: a usage error, status 2
        print(f"jaxuvms {args.command}: error: {exc}", file=sys.stderr)
        return 2
