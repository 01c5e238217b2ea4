"""What every integrator shares: the typical magnitude of each state (the absolute tolerances and the
scaling) and the output grid of a phase (``phase_grid``).

``state_scale(coordinates)`` is (2N,) for x = [q; qd]: 1 mm for the hub and the blade modes,
0.01 rad for the twist, 1 rad for the ball angles, and 1000 times those for the rates.
"""

from __future__ import annotations

import math

import numpy as np

SCALES = {"v_h": 1e-3, "w_h": 1e-3, "phi": 1e-2, "eta": 1e-3, "phi_b": 1.0}
RATE_SCALE = 1e3


def state_scale(coordinates: list[str]) -> np.ndarray:
    q = np.array([SCALES[c] if c in SCALES else SCALES[c.split("_")[0] if c.startswith("eta") else "phi_b"]
                  for c in coordinates])
    return np.concatenate([q, RATE_SCALE * q])


#: A phase shorter than this fraction of an output step is empty (its state carried over unchanged):
#: an event at 1e-300 s, or two events 1e-17 s apart.  No integrator can step across it (their
#: least step is a few eps * |t|), and nothing moves in it (1e-13 s at 15000 rpm).
EMPTY_PHASE = 1e-9


def empty_phase(t0: float, t1: float, dt: float) -> bool:
    """Whether the phase [t0, t1] (s) of output step ``dt`` is too short to integrate: an instant."""
    return t1 - t0 <= max(EMPTY_PHASE * dt, 64 * np.finfo(float).eps * max(abs(t0), abs(t1)))


def phase_grid(t0: float, t1: float, dt: float) -> np.ndarray:
    """The output grid every integrator uses for a phase: t0, t0 + dt, ..., t1 (t1 included, at
    least the two ends), evenly spaced."""
    return np.linspace(t0, t1, max(2, int(math.ceil((t1 - t0) / dt - 1e-9)) + 1))
