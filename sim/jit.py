"""numba compilation, or none.

Kernels are written once as plain numeric Python over numpy arrays and scalars. By default
they are compiled with numba; with ``SWARMRT_JIT=0`` they run as ordinary Python, which a
robot process uses: it decides for one robot per step, and not importing numba keeps it
near 40 MB of memory instead of ~150 MB.

So that both ways give bit-identical numbers, the kernels a robot runs use ``math``
functions on scalars (numba and CPython both call the C library for them) and
``sqrt(x*x + y*y)`` rather than ``hypot`` (whose implementations differ in the last bit).
"""

from __future__ import annotations

import os
import warnings

ENABLED = os.environ.get("SWARMRT_JIT", "1") != "0"

if ENABLED:
    from numba import njit as _njit

    def njit(*args, **kwargs):
        """numba.njit."""
        return _njit(*args, **kwargs)
else:
    # uint64 arithmetic wraps by design in the counter-based generator.
    warnings.filterwarnings("ignore", "overflow encountered", RuntimeWarning)

    def njit(*args, **kwargs):
        """No compilation: the decorated function runs as Python."""
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]
        return lambda f: f
