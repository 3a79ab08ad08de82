"""The ``jaxloco`` command.

Each subcommand lives next to the code it drives: a module listed in
``_COMMANDS`` exposes ``configure_parser(parser)``, which adds its options and sets
``parser.set_defaults(func=run)`` where ``run(args) -> int`` is the exit status.
Modules are imported only when their command is used (``--help`` stays fast).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import io
import sys

# name -> (module, one-line help)
_COMMANDS: dict[str, tuple[str, str]] = {
    "vhip-roa": ("jaxloco.studies.vhip_roa", "reproduce chapter 4: VHIP regions of attraction"),
    "plan": ("jaxloco.planners.cli", "plan CoM trajectories and footholds (chapter-5 MINLP)"),
    "sweep": ("jaxloco.sweeps", "capturability sweeps at scale (VHIP regions, LIP N-step)"),
    "stand": ("jaxloco.control.stand", "Atlas standing and push recovery with the momentum QP"),
}


_USES_MJX = {"sweep", "stand"}  # commands that may import mujoco.mjx while they run

# What mujoco.mjx prints to stdout on import when the optional warp-lang is missing;
# ``--impl warp`` reports that as an error of its own.
_MJX_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


@contextlib.contextmanager
def _without_mjx_notices():
    """Keep MJX's optional-backend notices out of stdout (the commands print JSON there)."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    finally:
        sys.stdout.writelines(
            line for line in buf.getvalue().splitlines(True) if not line.startswith(_MJX_NOTICES)
        )


def _build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxloco",
        description="Batched, differentiable legged-robot balance and walking in JAX.",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == chosen:
            with _without_mjx_notices():
                if name in _USES_MJX and importlib.util.find_spec("mujoco") is not None:
                    importlib.import_module("mujoco.mjx")  # its notices print once, here
                importlib.import_module(module).configure_parser(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jaxloco`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _build_parser(argv)
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        print(f"jaxloco {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
