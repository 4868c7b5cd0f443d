"""The rate-limited first-order lag in closed form (pure, no numpy needed):

    y'(t) = clip((u - y(t)) / tau, -r, r),   u constant over the interval.

While |u - y| > r tau the output ramps at +-r, for (|u - y| - r tau) / r s; from there (or at
once when |u - y| <= r tau) y(t) = u - (u - y_s) exp(-(t - t_s) / tau). tau <= 0 is no lag
(the output moves to u at the rate r); r = inf or r <= 0 is no rate limit.
"""

from __future__ import annotations

import math


def advance(y: float, u: float, h: float, tau: float, rate: float = math.inf) -> float:
    """y after h s of y' = clip((u - y) / tau, +-rate) from y, u held (closed form)."""
    if h <= 0.0:
        return y
    rate = rate if rate > 0.0 else math.inf
    e = u - y
    if tau <= 0.0:
        return u if abs(e) <= rate * h else y + math.copysign(rate * h, e)
    band = rate * tau
    if abs(e) > band:
        ramp = (abs(e) - band) / rate
        if h <= ramp:
            return y + math.copysign(rate * h, e)
        h -= ramp
        e = math.copysign(band, e)
    return u - e * math.exp(-h / tau)
