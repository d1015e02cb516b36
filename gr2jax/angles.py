"""Angle wrapping, the one copy every module uses (sim, control, data, eval).

Written with plain operators so that it takes NumPy and JAX arrays (and Python floats) alike:
`%` follows the divisor's sign in both, so the result lies in [-pi, pi), up to rounding (a value
a rounding step below -pi can come back as +pi).
"""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_pi(a):
    """Angles (radians) to [-pi, pi); NumPy or JAX arrays, or floats."""
    return (a + math.pi) % TWO_PI - math.pi
