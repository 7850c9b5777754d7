"""Tendon coupling for straight-routed tendons (Rucker & Webster 2011), as CasADi expressions.

Cut the robot at arc length s and take the distal part, rod *and* tendons, as one free body: the tendons
are then internal and the composite section carries, on top of the rod's own loads,

    Σ τ_i t_i  (force),      Σ τ_i r_i × t_i  (moment)        (body frame)

with t_i = q_i / |q_i|, q_i = v + u × r_i the tendon tangent. This is the only place the tendons enter
the model (:func:`cosserat.rod.section_loads` adds them to the material law). Their derivative with
respect to the strains w = (v, u) is Σ D_i τ_i P_i D_iᵀ with D_i = [I; r̂_i] and P_i = (I - t_i t_iᵀ)/|q_i|,
symmetric positive semi-definite, so the section stiffness stays symmetric positive definite; the model
takes it by automatic differentiation (:func:`cosserat.rod.section_jacobian`), never by hand.

Also here: the small unrolled linear algebra the rod's expressions share (cross-product matrix, LDLᵀ).
"""
from __future__ import annotations

import casadi as ca


def skew(a):
    """3-vector -> (3, 3) cross-product matrix â with â b = a × b."""
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def tendon_loads(offsets, v, u, tensions):
    """Tendon share of the section loads: force Σ τ_i t_i (3,) N and moment Σ τ_i r_i × t_i (3,) N m.

    Takes the tendon offsets r_i (a sequence of 3-vectors, m: numbers or CasADi symbols), the body strains
    v, u (3,) and the tensions (n,) N; returns CasADi expressions in the body frame.
    """
    force = ca.SX.zeros(3)
    moment = ca.SX.zeros(3)
    for i, r in enumerate(offsets):
        q = v + ca.cross(u, r)
        w = tensions[i] / ca.norm_2(q)      # τ_i t_i = w q_i: one division, so that AD of the law adds few
        force += w * q
        moment += w * ca.cross(r, q)
    return force, moment


def ldl_factor(A):
    """LDLᵀ factors (L as nested lists, d) of a small symmetric positive-definite CasADi matrix, unrolled."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        d[j] = A[j, j] - sum(L[j][k] * L[j][k] * d[k] for k in range(j))
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] * d[k] for k in range(j))) / d[j]
    return L, d


def ldl_solve(L, d, b):
    """x with L D Lᵀ x = b, from the factors of :func:`ldl_factor` (reusable for many right-hand sides)."""
    n = len(d)
    y = [None] * n
    for i in range(n):
        y[i] = b[i] - sum(L[i][k] * y[k] for k in range(i))
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = y[i] / d[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))
    return ca.vertcat(*x)


def spd_solve(A, b):
    """Solve A x = b for a small symmetric positive-definite CasADi matrix by an unrolled LDLᵀ factorisation."""
    return ldl_solve(*ldl_factor(A), b)
