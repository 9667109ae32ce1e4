"""The augmented barrier terms of many obstacles at once, with numpy across obstacles: the same formulas as
``AugmentedBarrier.terms_at`` (math.md, "Obstacle j and the augmented barrier"), one array per term.

For a few obstacles the scalar ``math`` path is faster (numpy's per-call overhead dominates); the controller
switches to this one from ``SequentialController.vectorize_from_k`` obstacles on (chosen by measurement).
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple, Sequence

import numpy as np

from companion.control.barrier import AugmentedBarrier, ObstacleState

_KIND_CODE = {"sigma1": 0, "sigma2": 1, "none": 2}


class BarrierArrays(NamedTuple):
    """Per-obstacle arrays of the fields of ``BarrierTerms`` (same names, same meaning)."""

    g: np.ndarray
    g_hat: np.ndarray
    g_hat_dot: np.ndarray
    h: np.ndarray
    a_f: np.ndarray
    a_m: np.ndarray
    c: np.ndarray
    s: np.ndarray
    p: np.ndarray


def obstacle_arrays(obstacles: Sequence[ObstacleState]) -> np.ndarray:
    """A (k, 9) array: centre x, y, velocity x, y, acceleration x, y, radius, radius rate, radius accel."""
    return np.array(
        [(*o.center_m, *o.velocity_m_s, *o.accel_m_s2, o.radius_m, o.radius_rate_m_s, o.radius_accel_m_s2)
         for o in obstacles], dtype=float).reshape(len(obstacles), 9)


class BarrierBank:
    """The parameters of a sequence of ``AugmentedBarrier``s as arrays, evaluated together."""

    def __init__(self, barriers: Sequence[AugmentedBarrier]) -> None:
        self.k = len(barriers)
        self.beta = np.array([b.beta for b in barriers], dtype=float)
        self.sigma_k1 = np.array([b.sigma_k1 for b in barriers], dtype=float)
        self.sigma_k2_per_m = np.array([b.sigma_k2_per_m for b in barriers], dtype=float)
        self.sigma_k3 = np.array([b.sigma_k3 for b in barriers], dtype=float)
        self.gamma_h = np.array([b.gamma_h for b in barriers], dtype=float)
        kinds = np.array([_KIND_CODE[b.kind] for b in barriers], dtype=int)
        self._masks = {code: kinds == code for code in (0, 1, 2) if np.any(kinds == code)}
        self._single = next(iter(self._masks)) if len(self._masks) == 1 else None
        ms = {(b._m, b._J, b._g) for b in barriers}
        if len(ms) > 1:
            raise ValueError(f"BarrierBank: barriers built with different model parameters {sorted(ms)}")
        self._m, self._J, self._g = ms.pop() if ms else (1.0, 1.0, 9.81)
        self._sigma2_scale = 2.0 * self.sigma_k1 / math.pi
        self._sigma1_dsigma_scale = -0.5 * self.sigma_k1 * self.sigma_k2_per_m
        if np.all(self.gamma_h == self.gamma_h[:1]) and self.k:
            self.gamma_h = float(self.gamma_h[0])  # one γ_h for all: a scalar multiply
        self._cache: PreparedObstacles | None = None

    def _sigma(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(σ(s), σ'(s), σ''(s)) per obstacle, each with its own kind."""
        if self._single is not None:
            return self._sigma_kind(self._single, s, slice(None))
        sigma = np.zeros_like(s)
        dsigma = np.zeros_like(s)
        ddsigma = np.zeros_like(s)
        for code, mask in self._masks.items():
            sigma[mask], dsigma[mask], ddsigma[mask] = self._sigma_kind(code, s[mask], mask)
        return sigma, dsigma, ddsigma

    def _sigma_kind(self, code: int, s: np.ndarray, sel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the formulas of barrier.sigma_terms, with its names k1, k2, k3 for σ's gains
        k1, k2, k3 = self.sigma_k1[sel], self.sigma_k2_per_m[sel], self.sigma_k3[sel]
        if code == 0:
            th = np.tanh(0.5 * (k3 - k2 * s))  # the scalar path's rounding: 1 − tanh² amplifies it
            dsigma = self._sigma1_dsigma_scale[sel] * (1.0 - th * th)
            return k1 * th, dsigma, dsigma * k2 * th
        if code == 1:
            u = k3 - k2 * s
            c = self._sigma2_scale[sel]
            d = 1.0 + u * u
            return c * np.arctan(u), -c * k2 / d, -2.0 * c * k2 * k2 * u / (d * d)
        z = np.zeros_like(s)
        return z, z, z

    def prepare(self, obstacles: Sequence[ObstacleState]) -> "PreparedObstacles":
        """The obstacles' arrays and the per-obstacle constants derived from them, reused while the caller
        passes the same (immutable) ``ObstacleState`` objects."""
        cache = self._cache
        if cache is not None and len(cache.obstacles) == len(obstacles) and all(
                map(operator.is_, cache.obstacles, obstacles)):
            return cache
        cache = PreparedObstacles(tuple(obstacles), obstacle_arrays(obstacles), self)
        self._cache = cache
        return cache

    def terms_at(self, px: float, py: float, st: float, ct: float, vx: float, vy: float, theta_rate: float,
                 obs) -> BarrierArrays:
        """All obstacles' terms (arguments as ``AugmentedBarrier.terms_at``); ``obs`` the obstacles (a sequence
        of ``ObstacleState``, in the barriers' order) or the result of :meth:`prepare`."""
        pre = obs if isinstance(obs, PreparedObstacles) else self.prepare(obs)
        if not pre.moving and not pre.growing:
            return self._terms_static(px, py, st, ct, vx, vy, theta_rate, pre)
        rx = px - pre.cx
        ry = py - pre.cy
        if pre.moving:
            rdx = vx - pre.cvx
            rdy = vy - pre.cvy
        else:  # static obstacles: ṙ is the vehicle's velocity (scalars, fewer array operations)
            rdx = vx
            rdy = vy
        s = rx * st + ry * ct
        p = rx * ct - ry * st
        v = rdx * st + rdy * ct
        w = rdx * ct - rdy * st
        sigma, dsigma, ddsigma = self._sigma(s)
        g = rx * rx + ry * ry - pre.beta_b2
        g_hat = g - sigma
        sdot = p * theta_rate + v
        g_hat_dot = 2.0 * (rx * rdx + ry * rdy) - dsigma * sdot
        if pre.growing:
            g_hat_dot -= pre.two_beta_b_bd
        gh = self.gamma_h
        h = gh * g_hat + g_hat_dot
        a_f = (2.0 * s - dsigma) / self._m
        a_m = p * dsigma / self._J
        # the σ' terms together: −σ' θ̇ (2w − sθ̇) + σ' g cosθ + σ' (sinθ ẍ_o + cosθ ÿ_o)
        inner = (theta_rate * theta_rate) * s - (2.0 * theta_rate) * w + self._g * ct
        c = gh * g_hat_dot + 2.0 * (rdx * rdx + rdy * rdy) - (2.0 * self._g) * ry - ddsigma * (sdot * sdot)
        if pre.accelerating:
            inner = inner + (st * pre.cax + ct * pre.cay)
            c -= 2.0 * (rx * pre.cax + ry * pre.cay)
        if pre.growing:
            c -= pre.two_beta_rad2
        c += dsigma * inner
        return BarrierArrays(g, g_hat, g_hat_dot, h, a_f, a_m, c, s, p)

    def _terms_static(self, px: float, py: float, st: float, ct: float, vx: float, vy: float, theta_rate: float,
                      pre: "PreparedObstacles") -> BarrierArrays:
        """Static obstacles of constant radius (ċ = c̈ = ḃ = b̈ = 0), with fewer array operations: ṙ is the
        vehicle's velocity, so v and w are scalars, and |r|² = s² + p², r·ṙ = s v + p w (q, q⊥ orthonormal)."""
        # (s, p) = ((p_v − c)·q, (p_v − c)·q⊥) for every obstacle in one product with the (2, k) centres
        rot = np.array(((st, ct), (ct, -st)))
        sp = np.array(((px * st + py * ct,), (px * ct - py * st,))) - rot @ pre.c_t
        s = sp[0]
        p = sp[1]
        v = vx * st + vy * ct
        w = vx * ct - vy * st
        sigma, dsigma, ddsigma = self._sigma(s)
        g = (s * s + p * p) - pre.beta_b2
        g_hat = g - sigma
        sdot = p * theta_rate + v
        g_hat_dot = np.array((2.0 * v, 2.0 * w)) @ sp - dsigma * sdot
        gh = self.gamma_h
        h = gh * g_hat + g_hat_dot
        a_f = (2.0 * s - dsigma) / self._m
        a_m = p * dsigma / self._J
        grav = self._g
        inner = (theta_rate * theta_rate) * s + (grav * ct - 2.0 * theta_rate * w)
        c = (gh * g_hat_dot + (2.0 * (vx * vx + vy * vy) - 2.0 * grav * py)) + (2.0 * grav) * pre.cy
        c -= ddsigma * (sdot * sdot)
        c += dsigma * inner
        return BarrierArrays(g, g_hat, g_hat_dot, h, a_f, a_m, c, s, p)

    def terms(self, x: Sequence[float], obstacles: Sequence[ObstacleState]) -> BarrierArrays:
        th = x[2]
        return self.terms_at(x[0], x[1], math.sin(th), math.cos(th), x[3], x[4], x[5], obstacles)


class PreparedObstacles:
    """Arrays of one set of obstacle states, with the constants the formulas need."""

    __slots__ = ("obstacles", "cx", "cy", "cvx", "cvy", "cax", "cay", "beta_b2", "two_beta_b_bd", "two_beta_rad2",
                 "moving", "accelerating", "growing", "c_t")

    def __init__(self, obstacles: tuple, arr: np.ndarray, bank: BarrierBank) -> None:
        self.obstacles = obstacles
        cols = arr.T.copy()
        self.cx, self.cy, self.cvx, self.cvy, self.cax, self.cay = cols[0], cols[1], cols[2], cols[3], cols[4], cols[5]
        b, bd, bdd = cols[6], cols[7], cols[8]
        beta = bank.beta
        self.beta_b2 = beta * b * b
        self.two_beta_b_bd = 2.0 * beta * b * bd
        self.two_beta_rad2 = 2.0 * beta * (bd * bd + b * bdd)
        self.moving = bool(np.any(cols[2:6] != 0.0))
        self.accelerating = bool(np.any(cols[4:6] != 0.0))
        self.growing = bool(np.any(cols[7:9] != 0.0))
        self.c_t = np.ascontiguousarray(cols[0:2])  # (2, k): centres x over y
