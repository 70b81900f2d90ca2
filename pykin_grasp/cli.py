"""The ``pykin-grasp`` command line: one sub-command per job, each a thin shell over the library.

Each stage adds its sub-command below with ``register(name, help, add_arguments, run)``; the
heavy imports happen inside ``run`` so that ``pykin-grasp --help`` stays instant.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable

_COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {}


def register(
    name: str,
    help: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    """Add the sub-command ``name``: ``add_arguments(parser)`` declares its flags, ``run(args)``
    does the job and returns the exit code."""
    _COMMANDS[name] = (help, add_arguments, run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pykin-grasp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, add_arguments, _) in _COMMANDS.items():
        add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


# Commands that choose their own torch threads (train: --threads).
_OWN_THREADS = {"train"}


def _torch_threads() -> None:
    """One torch CPU thread unless the user asked otherwise (PYKIN_GRASP_THREADS, or
    OMP_NUM_THREADS). The jobs besides training are thousands of small tensor operations; on a
    2-core machine with anything else running, two OpenMP threads spinning at every barrier made
    the first target pose 45.7 s instead of 0.8 s (measured, load 3)."""
    import os

    if "OMP_NUM_THREADS" in os.environ and "PYKIN_GRASP_THREADS" not in os.environ:
        return
    threads = os.environ.get("PYKIN_GRASP_THREADS", "1")
    try:
        count = int(threads)
    except ValueError:
        raise SystemExit(f"pykin-grasp: PYKIN_GRASP_THREADS must be a positive integer, got {threads!r}")
    if count < 1:
        raise SystemExit(f"pykin-grasp: PYKIN_GRASP_THREADS must be a positive integer, got {threads!r}")
    import torch

    torch.set_num_threads(count)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The exact command line, for the records a command writes (e.g. a checkpoint's).
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command not in _OWN_THREADS:
        _torch_threads()
    return int(_COMMANDS[args.command][2](args) or 0)


# evaluate: Table I of motion methods on a dataset split (pykin_grasp/metrics/command.py).
from pykin_grasp.metrics import command as _evaluate_command  # noqa: E402

register("evaluate", _evaluate_command.HELP, _evaluate_command.add_arguments, _evaluate_command.run)

# make-dataset: the procedural grasp-motion dataset (pykin_grasp/data/command.py).
from pykin_grasp.data import command as _make_dataset_command  # noqa: E402

register("make-dataset", _make_dataset_command.HELP, _make_dataset_command.add_arguments, _make_dataset_command.run)

# train: the in-betweening transformer (pykin_grasp/model/command.py).
from pykin_grasp.model import command as _train_command  # noqa: E402

register("train", _train_command.HELP, _train_command.add_arguments, _train_command.run)

# demo: the main job end to end on the default body model and data (pykin_grasp/demo.py).
from pykin_grasp import demo as _demo_command  # noqa: E402

register("demo", _demo_command.HELP, _demo_command.add_arguments, _demo_command.run)

# grasp: one motion of an object on a table, written and measured (pykin_grasp/pipeline/command.py).
from pykin_grasp.pipeline import command as _grasp_command  # noqa: E402

register("grasp", _grasp_command.HELP, _grasp_command.add_arguments, _grasp_command.run)

if __name__ == "__main__":
    sys.exit(main())
