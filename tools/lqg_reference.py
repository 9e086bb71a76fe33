#!/usr/bin/env python3
"""Reference gains of the LQG baseline from SciPy's DARE solver.

Builds the per-axis models of `src/control/lqg.rs` for the `[lqg]` section of
configs/default.toml and the sampling time t_s = 0.05 s, solves both Riccati equations with
scipy.linalg.solve_discrete_are (a Schur-method solver, independent of our fixed-point
iteration) and prints the LQR gain K, the steady-state Kalman gain L and the closed-loop
eigenvalues. `tests/integration/lqg_reference.rs` pins the printed numbers.

    pip install numpy scipy   # one-off; not needed to build or test
    python3 tools/lqg_reference.py
"""
import tomllib

import numpy as np
from scipy.linalg import solve_discrete_are

with open("configs/default.toml", "rb") as f:
    cfg = tomllib.load(f)
lqg = cfg["lqg"]
t = cfg["dynamics"]["sampling_time"]

a = np.array([[1.0, t, t * t / 2.0], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
b_jerk = np.array([[t**3 / 6.0], [t * t / 2.0], [t]])
b = -b_jerk
q = np.diag([lqg["q_pos"], lqg["q_vel"], lqg["q_acc"]])
r = np.array([[lqg["r_jerk"]]])
c = np.array([[1.0, 0.0, 0.0]])
w = b_jerk @ b_jerk.T * lqg["accel_jerk_std"] ** 2
v = np.array([[lqg["meas_std"] ** 2]])

p = solve_discrete_are(a, b, q, r)
k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
m = solve_discrete_are(a.T, c.T, w, v)
l = m @ c.T @ np.linalg.inv(c @ m @ c.T + v)

ctrl = np.linalg.eigvals(a - b @ k)
est = np.linalg.eigvals((np.eye(3) - l @ c) @ a)
print(f"t_s = {t}")
print("K =", ", ".join(f"{x:.12e}" for x in k.ravel()))
print("L =", ", ".join(f"{x:.12e}" for x in l.ravel()))
print("|eig(A - B K)| =", ", ".join(f"{x:.12f}" for x in sorted(abs(ctrl))))
print("|eig((I - L C) A)| =", ", ".join(f"{x:.12f}" for x in sorted(abs(est))))
