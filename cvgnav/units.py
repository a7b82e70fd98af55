"""Unit constants: SI inside the package, degrees and hours at the boundary.

Every conversion between the file/command-line units (deg, deg/s, deg/h,
deg/sqrt(h)) and SI (rad, rad/s, rad/sqrt(s)) goes through these constants, so
that the filter, the batch methods and the I/O share one definition and none
of them needs the simulator's truth module for it.
"""

import math

DEG = math.pi / 180.0
"""One degree in radians."""
DEG_PER_H = DEG / 3600.0
"""One deg/h in rad/s."""
DEG_PER_RT_H = DEG / 60.0
"""One deg/sqrt(h) in rad/sqrt(s) (sqrt(3600 s) = 60 sqrt(s))."""
DEG_PER_H_PER_RT_H = DEG_PER_H / 60.0
"""One deg/h/sqrt(h) in rad/s/sqrt(s)."""
PER_S_PER_RT_H = 1.0 / 60.0
"""One (1/s)/sqrt(h) in (1/s)/sqrt(s)."""
