"""Rotations from Euler angles, in the order and signs of :mod:`morphable.geometry.conventions`."""

from __future__ import annotations

import numpy as np

__all__ = ["euler_to_rotation", "rotation_derivatives", "rotation_to_euler"]


def euler_to_rotation(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """Rotation matrix ``Rz(roll) @ Ry(yaw) @ Rx(pitch)`` from angles in radians.

    Each factor is a right-handed rotation about its axis (counter-clockwise seen from
    the axis's positive end): positive pitch tips the nose (+z) down towards -y,
    positive yaw turns it towards +x, positive roll turns +y towards -x.

    Examples
    --------
    >>> np.round(euler_to_rotation(np.pi / 2, 0.0, 0.0) @ [0.0, 0.0, 1.0], 6) + 0.0
    array([ 0., -1.,  0.])
    >>> np.round(euler_to_rotation(0.0, np.pi / 2, 0.0) @ [0.0, 0.0, 1.0], 6) + 0.0
    array([1., 0., 0.])
    """
    rx, ry, rz = _factors(pitch, yaw, roll)
    return rz @ ry @ rx


def _factors(pitch: float, yaw: float, roll: float):
    """The right-handed axis rotations ``Rx(pitch), Ry(yaw), Rz(roll)``."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cr, sr = np.cos(roll), np.sin(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rx, ry, rz


def rotation_derivatives(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """``(3, 3, 3)`` float64: ``dR/d(pitch)``, ``dR/d(yaw)``, ``dR/d(roll)`` of
    ``R = Rz(roll) Ry(yaw) Rx(pitch)``.

    Examples
    --------
    >>> d = rotation_derivatives(0.1, 0.2, 0.3)
    >>> h = 1e-6
    >>> fd = (euler_to_rotation(0.1, 0.2 + h, 0.3) - euler_to_rotation(0.1, 0.2 - h, 0.3)) / (2 * h)
    >>> bool(np.allclose(d[1], fd, atol=1e-8))
    True
    """
    rx, ry, rz = _factors(pitch, yaw, roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cr, sr = np.cos(roll), np.sin(roll)
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sp, -cp], [0.0, cp, -sp]])
    dry = np.array([[-sy, 0.0, cy], [0.0, 0.0, 0.0], [-cy, 0.0, -sy]])
    drz = np.array([[-sr, -cr, 0.0], [cr, -sr, 0.0], [0.0, 0.0, 0.0]])
    return np.stack([rz @ ry @ drx, rz @ dry @ rx, drz @ ry @ rx])


def rotation_to_euler(rotation: np.ndarray) -> tuple[float, float, float]:
    """``(pitch, yaw, roll)`` in radians of a rotation, inverse of :func:`euler_to_rotation`.

    Yaw is in ``[-pi/2, pi/2]``; at yaw = ±pi/2 (gimbal lock) roll is set to 0.

    Examples
    --------
    >>> angles = rotation_to_euler(euler_to_rotation(0.1, -0.4, 0.2))
    >>> [round(a, 12) for a in angles]
    [0.1, -0.4, 0.2]
    """
    r = np.asarray(rotation, dtype=np.float64)
    yaw = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        pitch = float(np.arctan2(r[2, 1], r[2, 2]))
        roll = float(np.arctan2(r[1, 0], r[0, 0]))
    else:
        pitch, roll = float(np.arctan2(-r[1, 2], r[1, 1])), 0.0
    return pitch, yaw, roll
