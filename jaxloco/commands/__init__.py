"""The ``jaxloco`` command's subcommands, one module each (argparse, figures, result folders).

``vhip_roa``, ``sweep``, ``plan`` and ``stand`` each expose ``configure_parser(parser)`` and
``run(args) -> int``; :mod:`jaxloco.cli` maps the command names to them. What they share
(argument types, strict JSON files, the ``--json`` stdout convention) is in ``_common``.
Library code stays in the library modules; these modules only parse, call and write.
"""

from jaxloco.commands._common import bounded_int, finite_float, options_of, positive_float

__all__ = ["bounded_int", "finite_float", "options_of", "positive_float"]
