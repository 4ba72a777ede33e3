"""`python -m robot_ctl.cli ...` runs `robotctl ...`."""

from __future__ import annotations

import sys

from robot_ctl.cli import main

sys.exit(main())
