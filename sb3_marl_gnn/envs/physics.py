"""MPE particle physics, batched over env copies (no game rules here).

The same integrator as the Multi-Agent Particle Environments: velocity damping, force / mass,
speed clipping, then position update; soft contact forces ``c * d/|d| * k * log(1 + exp(-(|d| - s)/k))``
between every pair of overlapping collidable entities. Entities that may not move (landmarks,
disabled drones) still push the others.
"""

from __future__ import annotations

import numpy as np

# Below this distance two centres count as coincident: the contact direction is undefined, so the
# pair exerts no force instead of producing NaN (drones spawned on top of each other stay finite).
_MIN_DIST = 1e-9
_FAR = -30.0


def as_complex(xy: np.ndarray) -> np.ndarray:
    """View a C-contiguous ``(..., 2)`` float64 array as ``(...)`` complex numbers ``x + iy`` (no copy).

    Pairwise differences of 2D points broadcast much faster on one complex value than on a trailing
    axis of length 2, which is why the hot pairwise computations use this view.
    """
    return np.ascontiguousarray(xy, dtype=np.float64).view(np.complex128)[..., 0]


def contact_forces(
    pos: np.ndarray, sizes: np.ndarray, obstacles: np.ndarray, obstacle_sizes: np.ndarray,
    contact_force: float, contact_margin: float,
) -> np.ndarray:
    """Sum of the soft contact forces on each drone.

    Shapes:
        - pos: ``(E, A, 2)`` drone positions; sizes: ``(A,)``
        - obstacles: ``(E, L, 2)`` immovable entities (landmarks); obstacle_sizes: ``(L,)``
        - returns: ``(E, A)`` complex, ``F_x + i F_y``
    """
    entities = np.concatenate([pos, obstacles], axis=1) if obstacles.shape[1] else pos
    ent_sizes = np.concatenate([sizes, obstacle_sizes]) if obstacles.shape[1] else sizes
    z = as_complex(pos)
    delta = z[:, :, None] - as_complex(entities)[:, None, :]  # (E, A, N), from entity j to drone i
    dist = np.sqrt(delta.real**2 + delta.imag**2)
    x = (sizes[:, None] + ent_sizes[None, :] - dist) / contact_margin
    # log(1 + e^x) is below 1e-13 for x < -30: such pairs are far apart, so only near-contact pairs pay
    # for the transcendental functions (most pairs, most steps, are far apart).
    near = (x > _FAR) & (dist >= _MIN_DIST)  # the second test drops each drone's pair with itself
    force = np.zeros(z.shape, dtype=np.complex128)
    if near.any():
        scale = np.zeros_like(dist)
        scale[near] = contact_force * contact_margin * np.logaddexp(0.0, x[near]) / dist[near]
        force = (scale * delta).sum(axis=2)
    return force


def integrate(
    pos: np.ndarray, vel: np.ndarray, force: np.ndarray, movable: np.ndarray,
    mass: np.ndarray, max_speed: np.ndarray, dt: float, damping: float,
) -> None:
    """One MPE integration step, in place on ``pos`` and ``vel``.

    Shapes:
        - pos, vel: ``(E, A, 2)`` C-contiguous float64; force: ``(E, A)`` complex (``F_x + i F_y``)
        - movable: ``(E, A)`` bool; mass, max_speed: ``(A,)``
    """
    zv = vel.view(np.complex128)[..., 0]
    zp = pos.view(np.complex128)[..., 0]
    zv *= 1.0 - damping
    zv += force * (dt / mass)
    speed = np.abs(zv)
    factor = np.where(speed > max_speed, max_speed / np.maximum(speed, _MIN_DIST), 1.0)
    factor *= movable
    zv *= factor
    zp += zv * dt
