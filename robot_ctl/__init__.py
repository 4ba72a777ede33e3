"""robotctl: control stack for multi-legged AX-12A robots."""

from __future__ import annotations

__version__ = "0.1.0"
