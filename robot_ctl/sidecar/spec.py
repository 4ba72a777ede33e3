"""What the sidecar opens: telemetry (zenoh), a trial recording (MCAP), a NatNet ingest.

A spec travels as JSON in the pipe's first frame, so it holds only plain values.
"""

from __future__ import annotations

import base64
import json
from dataclasses import asdict, dataclass, field
from typing import Any

from robot_ctl.mocap.ingest import MocapTarget


@dataclass(frozen=True)
class TelemetrySpec:
    """Publish under robotctl/<robot>/…; `info` answers the info queryable (JSON text).

    listen / connect / config_file: the zenoh flags (`robot_ctl.telemetry.session`), None when
    not given.
    """

    robot: str
    info: str
    listen: list[str] | None = None
    connect: list[str] | None = None
    config_file: str | None = None


@dataclass(frozen=True)
class RecordSpec:
    """Record to `path` (the parent chose it) with trial metadata and attachments (name → bytes).
    `auto_named`: `path` is a default trial name (`default_trial_path`); when another run takes
    it before the sidecar creates it, the next free suffix is used (the ready line says which)."""

    path: str
    metadata: dict[str, Any]
    attachments: dict[str, bytes] = field(default_factory=dict)
    auto_named: bool = False


@dataclass(frozen=True)
class SidecarSpec:
    """Everything the sidecar opens; each part may be absent. `bus`: the servo bus the run
    drives ("sim", or its port; None where not known), for what a killed run leaves behind."""

    telemetry: TelemetrySpec | None = None
    record: RecordSpec | None = None
    mocap: MocapTarget | None = None
    bus: str | None = None

    def to_json(self) -> bytes:
        """The spec as JSON bytes (attachments base64)."""
        data = asdict(self)
        if self.record is not None:
            attachments = self.record.attachments
            data["record"]["attachments"] = {
                name: base64.b64encode(blob).decode() for name, blob in attachments.items()
            }
        return json.dumps(data).encode()

    @staticmethod
    def from_json(text: bytes) -> SidecarSpec:
        """The spec back from `to_json` bytes."""
        data = json.loads(text)
        record = data.get("record")
        if record is not None:
            record["attachments"] = {
                name: base64.b64decode(blob) for name, blob in record["attachments"].items()
            }
        return SidecarSpec(
            telemetry=TelemetrySpec(**data["telemetry"]) if data.get("telemetry") else None,
            record=RecordSpec(**record) if record else None,
            mocap=MocapTarget(**data["mocap"]) if data.get("mocap") else None,
            bus=data.get("bus"),
        )
