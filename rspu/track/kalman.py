"""Batched IMM (interacting multiple model) Kalman filter on the ground plane.

Common state of every model: [x, y, vx, vy, ax, ay] (ENU m, m/s, m/s^2); measurement = (x, y).
Models (see ``models``): "cv" constant velocity (acceleration forced to 0) with white-noise
acceleration, "ca" constant acceleration with white-noise jerk, "zv" zero velocity (standing).
The default set is quiet CV + manoeuvring CV + CA + ZV: a single CV filter cannot both keep a
stopped car's velocity at ~0 under 0.3 m position noise and follow braking/turns; the IMM picks
per frame. Everything is vectorised over N tracks (arrays (N, M, ...)) because per-track numpy
calls would blow the 2 ms budget for 50 tracks.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

LOG2PI = math.log(2.0 * math.pi)


D = 6  # state: x, y, vx, vy, ax, ay


def cv_model(dt: float, sigma_a: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant velocity (acceleration forced to 0) with white-noise acceleration sigma_a."""
    f = np.zeros((D, D))
    f[0, 0] = f[1, 1] = f[2, 2] = f[3, 3] = 1.0
    f[0, 2] = f[1, 3] = dt
    q = np.zeros((D, D))
    a, b, c = dt**4 / 4.0, dt**3 / 2.0, dt**2
    q[0, 0] = q[1, 1] = a
    q[0, 2] = q[2, 0] = q[1, 3] = q[3, 1] = b
    q[2, 2] = q[3, 3] = c
    return f, q * sigma_a**2


def ca_model(dt: float, sigma_j: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant acceleration with white-noise jerk sigma_j (tracks turns/braking without lag)."""
    f = np.eye(D)
    f[0, 2] = f[1, 3] = f[2, 4] = f[3, 5] = dt
    f[0, 4] = f[1, 5] = 0.5 * dt * dt
    g = np.array([dt**3 / 6.0, dt**2 / 2.0, dt])
    gg = np.outer(g, g) * sigma_j**2
    q = np.zeros((D, D))
    for ax in (0, 1):
        idx = [ax, ax + 2, ax + 4]
        q[np.ix_(idx, idx)] = gg
    return f, q


def zv_model(dt: float, sigma_p: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero velocity (standing still): position random walk sigma_p m/sqrt(s), velocity := 0."""
    f = np.zeros((D, D))
    f[0, 0] = f[1, 1] = 1.0
    q = np.zeros((D, D))
    q[0, 0] = q[1, 1] = sigma_p**2 * dt
    q[2, 2] = q[3, 3] = (0.02) ** 2  # keeps the velocity block non-degenerate for the mixing
    return f, q


_MODELS = {"cv": cv_model, "ca": ca_model, "zv": zv_model}


@lru_cache(maxsize=64)
def _models(dt: float, spec: tuple[tuple[str, float], ...]) -> tuple[np.ndarray, np.ndarray]:
    fs, qs = zip(*[_MODELS[k](dt, s) for k, s in spec])
    f, q = np.array(fs), np.array(qs)
    f.setflags(write=False)
    q.setflags(write=False)
    return f, q


def models(dt: float, spec: list[tuple[str, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Stack (F, Q) of the IMM models for a step dt: spec = [("cv"|"ca"|"zv", noise), ...]."""
    return _models(round(float(dt), 9), tuple(spec))


def switch_matrix(dt: float, rate: float, kinds: list[str]) -> np.ndarray:
    """Cached, read-only; see _switch_matrix."""
    return _switch_matrix(round(float(dt), 9), float(rate), tuple(kinds))


@lru_cache(maxsize=64)
def _switch_matrix(dt: float, rate: float, kinds: tuple[str, ...]) -> np.ndarray:
    """Markov model-switch matrix for dt: P(leave a model) = 1 - exp(-rate dt).

    Moving models switch among each other uniformly; a zero-velocity model is only entered from
    and left to model 0 (the quiet CV one): a car does not stop dead from a manoeuvre.
    """
    m = len(kinds)
    p = 1.0 - math.exp(-rate * max(dt, 0.0))
    allowed = np.ones((m, m), bool)
    np.fill_diagonal(allowed, False)
    for j, k in enumerate(kinds):
        if k == "zv":
            allowed[j, 1:] = False
            allowed[1:, j] = False
            allowed[j, 0] = allowed[0, j] = j != 0
    pi = np.zeros((m, m))
    for i in range(m):
        nb = np.flatnonzero(allowed[i])
        if len(nb):
            pi[i, nb] = p / len(nb)
            pi[i, i] = 1.0 - p
        else:
            pi[i, i] = 1.0
    pi.setflags(write=False)
    return pi


def mix_predict(
    x: np.ndarray, p: np.ndarray, mu: np.ndarray, dt: float, spec: list[tuple[str, float]],
    rate: float, zv_entry_speed: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IMM interaction + per-model prediction. x (N,M,D), p (N,M,D,D), mu (N,M).

    The switch into a zero-velocity model is scaled by exp(-0.5 (v / zv_entry_speed)^2) of the
    track's current speed: only a slow car can come to a stop within one step. Without this a
    fast car keeps ~1 % ZV probability that drags its fused speed down by ~1 %.

    Returns predicted (x, p, c) where c (N,M) are the predicted model probabilities.
    """
    n, m = mu.shape
    if n == 0:
        return x.copy(), p.copy(), mu.copy()
    kinds = [k for k, _ in spec]
    pi = switch_matrix(dt, rate, kinds)
    if "zv" in kinds:
        z = kinds.index("zv")
        v = (mu[:, None, :] @ x[:, :, 2:4])[:, 0]
        scale = np.exp(-0.5 * (np.hypot(v[:, 0], v[:, 1]) / zv_entry_speed) ** 2)
        pi = np.broadcast_to(pi, (n, m, m)).copy()
        enter = pi[:, 0, z] * scale
        pi[:, 0, 0] += pi[:, 0, z] - enter
        pi[:, 0, z] = enter
        c = (mu[:, None, :] @ pi)[:, 0]
        c = np.maximum(c, 1e-12)
        w = mu[:, :, None] * pi / c[:, None, :]
    else:
        c = mu @ pi  # c_j = sum_i mu_i pi_ij
        c = np.maximum(c, 1e-12)
        w = mu[:, :, None] * pi[None] / c[:, None, :]  # (N, i, j) mixing weights
    wt = np.swapaxes(w, 1, 2)  # (N, j, i)
    x0 = wt @ x  # (N, j, D)
    dx = x[:, :, None, :] - x0[:, None, :, :]  # (N, i, j, D)
    dxt = dx.transpose(0, 2, 3, 1)  # (N, j, D, i)
    p0 = (wt @ p.reshape(n, m, D * D)).reshape(n, m, D, D)
    p0 += (dxt * wt[:, :, None, :]) @ np.swapaxes(dxt, 2, 3)  # spread of the means
    if dt > 0.0:
        f, q = models(dt, spec)
        xp = (f @ x0[..., None])[..., 0]
        pp = f @ p0 @ np.swapaxes(f, -1, -2) + q
    else:
        xp, pp = x0, p0
    return xp, pp, c


def combine(x: np.ndarray, p: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched single Gaussian of the model mixture: (N,D), (N,D,D)."""
    n, m = mu.shape
    xc = (mu[:, None, :] @ x)[:, 0]
    d = x - xc[:, None, :]
    pc = (mu[:, None, :] @ p.reshape(n, m, D * D)).reshape(n, D, D)
    pc += np.swapaxes(d * mu[..., None], 1, 2) @ d
    return xc, pc


def inv2(a: np.ndarray, b: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, ...]:
    """Closed-form inverse of symmetric 2x2 [[a, b], [b, d]] (any shape): (ia, ib, id, det)."""
    det = np.maximum(a * d - b * b, 1e-12)
    return d / det, -b / det, a / det, det


def update(
    xp: np.ndarray, pp: np.ndarray, c: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IMM measurement update of K matched tracks with position z (K,2), covariance r (K,2,2).

    xp (K,M,D), pp (K,M,D,D), c (K,M) -> updated (x, p, mu).
    """
    nu = z[:, None, :] - xp[..., :2]  # (K, M, 2)
    s = pp[..., :2, :2] + r[:, None]
    ia, ib, idd, det = inv2(s[..., 0, 0], s[..., 0, 1], s[..., 1, 1])
    sinv = np.stack([np.stack([ia, ib], -1), np.stack([ib, idd], -1)], -2)  # (K, M, 2, 2)
    pht = pp[..., :, :2]  # P H^T, (K, M, D, 2)
    k = pht @ sinv
    x = xp + (k @ nu[..., None])[..., 0]
    p = pp - k @ np.swapaxes(pht, -1, -2)
    p = 0.5 * (p + np.swapaxes(p, -1, -2))
    d2 = ia * nu[..., 0] ** 2 + 2.0 * ib * nu[..., 0] * nu[..., 1] + idd * nu[..., 1] ** 2
    loglik = -0.5 * d2 - 0.5 * np.log(det) - LOG2PI
    logw = np.log(np.maximum(c, 1e-300)) + loglik
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    mu = w / w.sum(axis=1, keepdims=True)
    mu = np.maximum(mu, 1e-6)  # never let a model die completely (it must be able to come back)
    mu /= mu.sum(axis=1, keepdims=True)
    return x, p, mu
