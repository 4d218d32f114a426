"""Forward kinematics of the hand model, vectorised over a batch of poses.

``forward_kinematics(poses)`` maps poses (..., 27) to joint positions
(..., 20, 3) in millimetres in the camera frame.  The kernel is compiled with
numba (parallel over the batch); the first call pays the compilation.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from dbtools.handmodel import DEFAULT_MODEL, N_POINTS, N_POSE, HandModel

# Angle indices per digit: flex1, abd1, flex2, abd2 (-1 = none), flex3.
_DIGIT_DOF = np.array(
    [[6, 7, 8, 9, 10]] + [[b, b + 1, b + 2, -1, b + 3] for b in (11, 15, 19, 23)], dtype=np.int64
)


@nb.njit(cache=True)
def _rotvec_into(rx: float, ry: float, rz: float, out: np.ndarray) -> None:
    """Rodrigues' formula: rotation vector (radians) -> 3x3 rotation matrix, written into ``out``."""
    th = np.sqrt(rx * rx + ry * ry + rz * rz)
    if th < 1e-12:  # first order: I + [r]x
        out[0, 0], out[0, 1], out[0, 2] = 1.0, -rz, ry
        out[1, 0], out[1, 1], out[1, 2] = rz, 1.0, -rx
        out[2, 0], out[2, 1], out[2, 2] = -ry, rx, 1.0
        return
    kx, ky, kz = rx / th, ry / th, rz / th
    c, s = np.cos(th), np.sin(th)
    v = 1.0 - c
    out[0, 0] = c + kx * kx * v
    out[0, 1] = kx * ky * v - kz * s
    out[0, 2] = kx * kz * v + ky * s
    out[1, 0] = ky * kx * v + kz * s
    out[1, 1] = c + ky * ky * v
    out[1, 2] = ky * kz * v - kx * s
    out[2, 0] = kz * kx * v - ky * s
    out[2, 1] = kz * ky * v + kx * s
    out[2, 2] = c + kz * kz * v


@nb.njit(cache=True)
def rotvec_to_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rodrigues' formula: rotation vector (radians) -> 3x3 rotation matrix."""
    out = np.empty((3, 3))
    _rotvec_into(rx, ry, rz, out)
    return out


@nb.njit(cache=True, inline="always")
def _mul_rz_rx(r, a, f, tmp):
    """r <- r @ Rz(a) @ Rx(f), in place (tmp is a 3x3 scratch array)."""
    ca, sa = np.cos(a), np.sin(a)
    cf, sf = np.cos(f), np.sin(f)
    # m = Rz(a) @ Rx(f)
    m00, m01, m02 = ca, -sa * cf, sa * sf
    m10, m11, m12 = sa, ca * cf, -ca * sf
    m21, m22 = sf, cf
    for i in range(3):
        r0, r1, r2 = r[i, 0], r[i, 1], r[i, 2]
        tmp[i, 0] = r0 * m00 + r1 * m10
        tmp[i, 1] = r0 * m01 + r1 * m11 + r2 * m21
        tmp[i, 2] = r0 * m02 + r1 * m12 + r2 * m22
    r[:, :] = tmp


@nb.njit(cache=True)
def _fk_one(pose, lengths, bases, base_rot, abd_sign, dof, out, rw, r, tmp):
    _rotvec_into(pose[0], pose[1], pose[2], rw)
    for k in range(5):
        for i in range(3):
            acc = pose[3 + i]
            for j in range(3):
                acc += rw[i, j] * bases[k, j]
            out[4 * k, i] = acc
            for j in range(3):
                r[i, j] = (
                    rw[i, 0] * base_rot[k, 0, j]
                    + rw[i, 1] * base_rot[k, 1, j]
                    + rw[i, 2] * base_rot[k, 2, j]
                )
        for seg in range(3):
            if seg == 0:
                a = abd_sign[k] * pose[dof[k, 1]]
                f = pose[dof[k, 0]]
            elif seg == 1:
                a = abd_sign[k] * pose[dof[k, 3]] if dof[k, 3] >= 0 else 0.0
                f = pose[dof[k, 2]]
            else:
                a = 0.0
                f = pose[dof[k, 4]]
            _mul_rz_rx(r, a, f, tmp)
            ln = lengths[k, seg]
            for i in range(3):
                out[4 * k + seg + 1, i] = out[4 * k + seg, i] + ln * r[i, 1]


@nb.njit(cache=True, parallel=True)
def _fk_batch(poses, lengths, bases, base_rot, abd_sign, dof, out):
    n = poses.shape[0]
    n_chunks = min(n, 64)
    for c in nb.prange(n_chunks):
        rw = np.empty((3, 3))
        r = np.empty((3, 3))
        tmp = np.empty((3, 3))
        for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
            _fk_one(poses[i], lengths, bases, base_rot, abd_sign, dof, out[i], rw, r, tmp)


@nb.njit(cache=True)
def _fk_serial(poses, lengths, bases, base_rot, abd_sign, dof, out):
    """``_fk_batch`` on the calling thread: a few poses cost less than waking the pool."""
    rw = np.empty((3, 3))
    r = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for i in range(poses.shape[0]):
        _fk_one(poses[i], lengths, bases, base_rot, abd_sign, dof, out[i], rw, r, tmp)


#: batches up to this size run on the calling thread (``_fk_serial``)
_SERIAL_MAX = 64


def forward_kinematics(poses: np.ndarray, model: HandModel = DEFAULT_MODEL) -> np.ndarray:
    """Joint and fingertip positions of poses.

    Parameters
    ----------
    poses : array (..., 27)
        Wrist rotation vector (rad), wrist translation (mm), 21 joint angles (rad).
    model : HandModel

    Returns
    -------
    array (..., 20, 3), float64, millimetres, in the order of ``POINT_NAMES``.
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.shape[-1] != N_POSE:
        raise ValueError(f"poses must have last dimension {N_POSE}, got shape {p.shape}")
    lead = p.shape[:-1]
    flat = np.ascontiguousarray(p.reshape(-1, N_POSE))
    out = np.empty((flat.shape[0], N_POINTS, 3))
    kernel = _fk_serial if flat.shape[0] <= _SERIAL_MAX else _fk_batch
    kernel(flat, model.lengths, model.bases, model.base_rot, model.abd_sign, _DIGIT_DOF, out)
    return out.reshape(lead + (N_POINTS, 3))


def wrist_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 hand-frame -> camera transform (mm) of one pose (27,)."""
    p = np.asarray(pose, dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = rotvec_to_matrix(p[0], p[1], p[2])
    m[:3, 3] = p[3:6]
    return m
