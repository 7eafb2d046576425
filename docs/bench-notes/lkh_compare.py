#!/usr/bin/env python3
"""Offline reference: LKH-3 (via the `elkai` PyPI package) on the 300-stroke order instance.

LKH's licence is non-commercial: this script is a benchmark aid only, never shipped.

Model (open strokes, either direction, open path from home): every stroke i is two nodes
a_i, b_i joined by a *forced* edge (cost 0; every other edge costs +M, so an optimal tour
uses all forced edges); node H (home) and a dummy D with a forced edge H–D and cost 0 from
D to every endpoint, which opens the tour into a path starting at H and ending anywhere.
Pen-up travel = tour cost − (#unforced edges)·M.

Usage: cargo test -p portrait-service --test order_lkh -- --ignored --nocapture
       pip install elkai && python3 docs/bench-notes/lkh_compare.py target/order_instance_300.json
"""
import json
import math
import sys
import time

import elkai

inst = json.load(open(sys.argv[1]))
ends = inst["ends"]
home = inst["home"]
n = len(ends)
pts = [home, None] + [p for e in ends for p in e]  # 0 = H, 1 = D, 2+2i = a_i, 3+2i = b_i
N = len(pts)
SCALE = 1000.0  # mm → µm integers
M = 10**7
forced = {(0, 1), (1, 0)}
for i in range(n):
    a, b = 2 + 2 * i, 3 + 2 * i
    forced |= {(a, b), (b, a)}


def cost(u, v):
    if u == v:
        return 0
    if (u, v) in forced:
        return 0
    if u == 1 or v == 1:
        return M  # D connects to any endpoint for free (M is subtracted below)
    d = math.dist(pts[u], pts[v])
    return M + int(round(d * SCALE))


matrix = [[cost(u, v) for v in range(N)] for u in range(N)]
t = time.time()
tour = elkai.DistanceMatrix(matrix).solve_tsp(runs=10)
dt = time.time() - t
tour = tour[:-1] if tour[0] == tour[-1] else tour
edges = list(zip(tour, tour[1:] + tour[:1]))
unforced = [e for e in edges if e not in forced]
pen_up = sum(matrix[u][v] - M for u, v in unforced) / SCALE
assert all(((2 + 2 * i, 3 + 2 * i) in edges or (3 + 2 * i, 2 + 2 * i) in edges) for i in range(n))
print(f"strokes {n}: LKH-3 {pen_up:.1f} mm in {dt:.1f} s; greedy {inst['greedy_mm']:.1f}, "
      f"ours {inst['ours_mm']:.1f} ({100 * (inst['ours_mm'] / pen_up - 1):+.1f}% vs LKH), "
      f"ours 10 s {inst['ours_10s_mm']:.1f} ({100 * (inst['ours_10s_mm'] / pen_up - 1):+.1f}%)")
