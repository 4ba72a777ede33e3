"""matplotlib as robotctl draws its figures: to files (Agg), in matplotlib's own default style.

Whatever the user's matplotlibrc says: one with `text.usetex: True` on a PC without LaTeX had
made every figure fail (and the report written with them), and any would restyle the figures
differently on each lab PC. Import `plt` from here, never matplotlib.pyplot directly.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
matplotlib.rcdefaults()

import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plt"]
