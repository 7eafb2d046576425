#!/usr/bin/env python3
"""How fast the ARM-95's pen tip can accelerate in the board plane under the joint acceleration
limits alone, at poses sampled from one drawing, for docs/benchmarks.md: the worst direction's
capacity (m/s²) with the tool's orientation held (what the planner does), with the rotation about
the pen axis free, and with the pen free to tilt. It is static (joint velocity products are left
out) and says what a planner that let the pen tilt could gain at most, not what one would get.

The forward kinematics are the agent's (DH, signs, offsets, flange flip); the script checks them
against the drawing's own tip positions and prints the worst mismatch.

usage: tools/accel_capacity.py TRAJECTORY_JSON [LIMIT_SCALE] [TOOL_MM]
Needs numpy and scipy (e.g. python3 -m venv /tmp/venv && /tmp/venv/bin/pip install scipy).
"""
import json
import sys

import numpy as np
from scipy.optimize import linprog

D1, A2, A3, D4, D5, D6 = 0.170, -0.45999, -0.37999, 0.135, 0.110, 0.061
SIGN = np.array([1, -1, -1, -1, 1, -1.0])
OFFSET = np.array([0, -np.pi / 2, 0, -np.pi / 2, 0, np.pi])
COS_ALPHA, SIN_ALPHA = [0, 1, 1, 0, 0, 1], [1, 0, 0, 1, -1, 0]
A, D = [0, A2, A3, 0, 0, 0], [D1, 0, 0, D4, D5, D6]
NOMINAL_ACCEL = 6.28


def fk(q, tool_m):
    th = SIGN * q + OFFSET
    t = np.eye(4)
    for i in range(6):
        c, s, ca, sa = np.cos(th[i]), np.sin(th[i]), COS_ALPHA[i], SIN_ALPHA[i]
        t = t @ np.array([[c, -s * ca, s * sa, A[i] * c], [s, c * ca, -c * sa, A[i] * s],
                          [0, sa, ca, D[i]], [0, 0, 0, 1]])
    rot = t[:3, :3].copy()
    rot[:, 1:] *= -1  # the flange's x-flip
    return t[:3, 3] + rot[:, 2] * tool_m, rot


def jacobian(q, tool_m):
    p0, r0 = fk(q, tool_m)
    j, h = np.zeros((6, 6)), 1e-7
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = h
        p, r = fk(q + dq, tool_m)
        w = (r @ r0.T - np.eye(3)) / h
        j[:3, k] = (p - p0) / h
        j[3:, k] = [w[2, 1], w[0, 2], w[1, 0]]
    return j, r0


def capacity(j, rot, limit, mode):
    """The least, over in-plane directions, of the largest tip acceleration along it."""
    worst = np.inf
    for ang in np.linspace(0, np.pi, 12, endpoint=False):
        d = np.array([np.cos(ang), np.sin(ang), 0.0])
        rows = [np.r_[j[i], -d[i]] for i in range(3)]
        if mode == "held":
            rows += [np.r_[j[i], 0.0] for i in range(3, 6)]
        elif mode == "yaw free":
            rows += [np.r_[axis @ j[3:], 0.0] for axis in (rot[:, 0], rot[:, 1])]
        r = linprog(np.r_[np.zeros(6), -1.0], A_eq=np.array(rows), b_eq=np.zeros(len(rows)),
                    bounds=[(-limit, limit)] * 6 + [(0, None)])
        worst = min(worst, r.x[-1])
    return worst


def main() -> None:
    t = json.load(open(sys.argv[1]))
    scale = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
    tool_m = (float(sys.argv[3]) if len(sys.argv) > 3 else 150.0) * 1e-3
    q, tcp, down = np.array(t["joints"]), np.array(t["tcp"]), t["pen_down"]
    poses = [k for k in range(0, len(q), 150) if down[k]]
    mismatch = max(np.linalg.norm(fk(q[k], tool_m)[0] - tcp[k]) for k in poses)
    print(f"{len(poses)} pen-down poses; FK against the drawing's tip: {mismatch * 1e3:.2e} mm")
    limit = NOMINAL_ACCEL * scale
    jacobians = [jacobian(q[k], tool_m) for k in poses]
    for mode in ("held", "yaw free", "tilt free"):
        caps = [capacity(j, rot, limit, mode) for j, rot in jacobians]
        print(f"orientation {mode}: worst-direction capacity median {np.median(caps):.3f}, "
              f"least {min(caps):.3f} m/s²")


if __name__ == "__main__":
    main()
