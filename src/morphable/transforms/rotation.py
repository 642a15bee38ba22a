"""Rotations from Euler angles, in the order and signs of :mod:`morphable.geometry.conventions`."""

from __future__ import annotations

import numpy as np

__all__ = ["euler_to_rotation", "rotation_to_euler"]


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
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cr, sr = np.cos(roll), np.sin(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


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
