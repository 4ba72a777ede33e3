"""The trial's sidecar process: zenoh telemetry, MCAP recording and the NatNet ingest.

The control loop runs alone in its process and hands every message, framed, to a pipe
(`SidecarLink`); the sidecar (`python -m robot_ctl.sidecar`) publishes and records them. Helper
threads in the loop's own process would compete with it for the interpreter lock: measured with
tools/bench/loop.py, a loop thread that wakes while a telemetry or recorder thread holds the lock
waits up to the 5 ms switch interval, which put the 200 Hz interval-error p99 at ~1.2 ms.
"""

from __future__ import annotations

from robot_ctl.sidecar.link import SidecarGone, SidecarLink
from robot_ctl.sidecar.spec import RecordSpec, SidecarSpec, TelemetrySpec

__all__ = [
    "RecordSpec",
    "SidecarGone",
    "SidecarLink",
    "SidecarSpec",
    "TelemetrySpec",
]
