"""``python -m jaxloco``: the ``jaxloco`` command."""

import sys

from jaxloco.cli import main

sys.exit(main())
