"""Counter-based randomness.

A draw is a pure function of ``(seed, entity, step, stream, index)``: there is no generator
state, so a robot's draws do not depend on which other robots or worlds share its batch, on
the process layout, or on the order in which messages arrive (DESIGN §4).

The mixer is SplitMix64's finaliser applied to a combination of the counters; it passes
BigCrush when used as a counter-based generator and costs a handful of vectorised integer
operations per draw.
"""

from __future__ import annotations

import enum
import zlib

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / float(1 << 53)


class Stream(enum.IntEnum):
    """Independent random streams; one per kind of draw."""

    IR_NOISE = 1
    UWB_NOISE = 2
    ODOMETRY_SLIP = 3
    RANDOM_WALK = 4
    PDC = 5
    VFH = 6
    IMPAIRMENT = 7
    SPAWN = 8
    SYSTEM = 9
    MAP = 10


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def bits(seed: int, entity, step, stream: int, index=0) -> np.ndarray:
    """64 random bits per element; all counter arguments broadcast against each other."""
    with np.errstate(over="ignore"):
        z = np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GOLDEN
        z = _mix(z + np.asarray(entity, dtype=np.uint64) * _GOLDEN)
        z = _mix(z + np.asarray(step, dtype=np.uint64) * _GOLDEN)
        z = _mix(z + np.uint64(stream) * _GOLDEN)
        z = _mix(z + np.asarray(index, dtype=np.uint64) * _GOLDEN)
    return z


def uniform(seed: int, entity, step, stream: int, index=0) -> np.ndarray:
    """Uniform floats in [0, 1), one per broadcast element of the counters."""
    return (bits(seed, entity, step, stream, index) >> np.uint64(11)).astype(np.float64) * _TO_UNIT


def normal(seed: int, entity, step, stream: int, index=0) -> np.ndarray:
    """Standard normal floats (Box-Muller on two counter-based uniforms)."""
    index = np.asarray(index, dtype=np.uint64) * np.uint64(2)
    u1 = uniform(seed, entity, step, stream, index)
    u2 = uniform(seed, entity, step, stream, index + np.uint64(1))
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)


def key_id(text: str) -> int:
    """A stable 32-bit id for a string (a key expression, a receiver name).

    Python's ``hash`` is salted per process, so it cannot name an entity across processes.
    """
    return zlib.crc32(text.encode("utf-8"))
