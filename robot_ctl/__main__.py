"""`python -m robot_ctl ...` runs `robotctl ...`."""

from __future__ import annotations

import sys

from robot_ctl.cli import main

sys.exit(main())
