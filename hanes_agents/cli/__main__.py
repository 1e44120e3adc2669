"""``python -m hanes_agents.cli``."""

import sys

from hanes_agents.cli import main

sys.exit(main())
