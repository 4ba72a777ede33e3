"""robot_ctl.telemetry: live zenoh telemetry of robotctl.

- `keys`: key expressions `robotctl/<robot>/cmd|state|loop|event|mocap`, `.../alive`, `.../info`.
- `session`: local-only zenoh configs, the shared `--zenoh-*` flags, `open_session` (always closes).
- `publisher`: `TelemetryPublisher`, the never-blocking hand-off from the control loop.
- `monitor`: the view logic of `robotctl monitor`.

Submodules are imported on demand (`keys` and `monitor` do not load zenoh).
"""
