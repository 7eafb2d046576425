#!/usr/bin/env python3
"""Pen speed along one drawing (docs/speed.png) from trajectory.json files of `robot-agent plan`.

usage: tools/speed_plot.py OUT.png LABEL=trajectory.json [LABEL=trajectory.json ...]
Needs matplotlib (e.g. python3 -m venv /tmp/venv && /tmp/venv/bin/pip install matplotlib).
"""
import json
import math
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def speeds(t):
    dt, tcp, down = t["dt_s"], t["tcp"], t["pen_down"]
    v = [math.dist(tcp[i + 1], tcp[i]) / dt * 1e3 for i in range(len(tcp) - 1)]
    return [i * dt for i in range(len(v))], v, down[:-1]


def main() -> None:
    out, runs = sys.argv[1], [a.split("=", 1) for a in sys.argv[2:]]
    fig, axes = plt.subplots(len(runs), 1, figsize=(11, 2.8 * len(runs)), sharex=True, squeeze=False)
    for ax, (label, path) in zip(axes[:, 0], runs):
        t = json.load(open(path))
        ts, v, down = speeds(t)
        up = [x if not d else math.nan for x, d in zip(v, down)]
        dn = [x if d else math.nan for x, d in zip(v, down)]
        ax.plot(ts, up, lw=0.6, color="0.6", label="pen up")
        ax.plot(ts, dn, lw=0.8, color="C3", label="pen down")
        ax.axhline(250, color="k", lw=0.6, ls="--", label="tool-speed cap")
        pd = sorted(x for x, d in zip(v, down) if d)
        med = pd[len(pd) // 2] if pd else 0.0
        # The bound (every lift full); newer binaries also report it as planned.
        bound = t.get("lower_bound_full_lift_s", t["lower_bound_s"])
        ax.set_title(f"{label}: {t['duration_s']:.1f} s (lower bound {bound:.1f} s), "
                     f"pen-down median {med:.0f} mm/s", fontsize=9)
        ax.set_ylabel("pen speed (mm/s)")
        ax.set_ylim(0, 270)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
