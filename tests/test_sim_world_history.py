"""The simulated world's history over a long (untimed) `run --sim` (review24f).

`sim_backend.world.HISTORY_FULL_S` says the world keeps its last 20 s at full rate and thins
older samples to every 10th. `_Buffer` thinned only when its arrays were full, so after each
doubling of the arrays the full-rate part grows until the new capacity is reached: fed as a
1200 s+ trial feeds it (1 ms step, 40-sample batches), it held 279 s at full rate at 45 min and
its arrays had doubled to 84 MiB there (10.5 -> 21 -> 42 -> 84 MiB at about 5, 10, 20 and 45 min),
where the thinned history itself is 1 MiB a minute.

No physics runs: the samples go straight into `_Buffer`, as `SimWorld._integrate_pending`
appends them, so the test takes about a second.
"""

from __future__ import annotations

import numpy as np

from sim_backend.world import HISTORY_FULL_S, _Buffer

JOINTS = 17  # body60 on the shipped robot_n6: 17 servos
STEP_S = 0.001  # the world's default step_ms 1
BATCH = 40  # the world integrates 40 ms of samples at a time


def _feed(minutes: float):
    """Yield (t, buffer) after each simulated minute of samples fed into a fresh _Buffer."""
    buf = _Buffer(JOINTS, 0)
    pose = np.zeros((BATCH, 3))
    q = np.zeros((BATCH, JOINTS))
    imp = np.zeros((BATCH, 0, 2))
    t = 0.0
    next_mark = 60.0
    while t < minutes * 60.0:
        ts = t + STEP_S * np.arange(1, BATCH + 1)
        buf.append(ts, pose, q, imp)
        t = float(ts[-1])
        if t >= next_mark - 1e-9:
            yield t, buf
            next_mark += 60.0


def test_full_rate_part_stays_near_history_full_s_over_an_hour() -> None:
    worst = (0.0, 0.0)
    for t, buf in _feed(60):
        full_rate_s = float(buf.t[buf.n - 1] - buf.t[buf.coarse]) if buf.n > buf.coarse else 0.0
        worst = max(worst, (full_rate_s, t))
    # Twice HISTORY_FULL_S leaves room for the batch that triggers the thinning.
    assert worst[0] <= 2 * HISTORY_FULL_S, (
        f"the world kept {worst[0]:.0f} s of samples at full rate at {worst[1] / 60:.0f} min "
        f"(HISTORY_FULL_S = {HISTORY_FULL_S:.0f} s)"
    )


def test_samples_kept_are_those_of_the_thinned_history() -> None:
    """From 10 minutes on the history holds about every 10th sample older than HISTORY_FULL_S
    plus the last HISTORY_FULL_S whole; 20 % above that is allowed (up to twice HISTORY_FULL_S
    is kept at full rate before it is thinned, which early in a trial is more)."""
    worst = (0.0, 0.0, 0, 0)
    for t, buf in _feed(60):
        if t < 600.0:
            continue
        ideal = round((t - HISTORY_FULL_S) / (10 * STEP_S)) + round(HISTORY_FULL_S / STEP_S)
        worst = max(worst, (buf.n / ideal, t, buf.n, ideal))
    ratio, t, kept, ideal = worst
    row_bytes = 8 * (1 + 3 + JOINTS)
    assert ratio <= 1.2, (
        f"at {t / 60:.0f} min the history held {kept} samples ({kept * row_bytes / 2**20:.0f} MiB),"
        f" {ratio:.1f} times the {ideal} ({ideal * row_bytes / 2**20:.0f} MiB) of a thinned one"
    )
