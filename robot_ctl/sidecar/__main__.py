"""`python -m robot_ctl.sidecar`: the trial's telemetry/recording process (see process.py)."""

from __future__ import annotations

import sys

from robot_ctl.sidecar.process import main

sys.exit(main())
