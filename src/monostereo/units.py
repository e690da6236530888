"""Unit constants. Internal units are SI (metre, second, radian); multiply to convert in.

>>> 3 * KILOMETRE
3000.0
>>> round(180 * DEGREE, 12) == round(3.141592653589793, 12)
True
"""

from __future__ import annotations

import math

METRE = 1.0
KILOMETRE = 1000.0
MILLIMETRE = 1e-3
MICROMETRE = 1e-6
SECOND = 1.0
RADIAN = 1.0
DEGREE = math.pi / 180.0
