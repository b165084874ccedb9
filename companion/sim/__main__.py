"""``python -m companion.sim``: the same as ``companion sim``."""

import sys

from companion.sim.cli import sim_main

sys.exit(sim_main())
