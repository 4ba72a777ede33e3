"""Simulation backend: AX-12A emulator, virtual U2D2, loopback driver, simulated world and mocap."""
