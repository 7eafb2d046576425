#!/usr/bin/env python3
"""Drawing-time table for docs/benchmarks.md: runs `robot-agent plan` on every plan.json under
PLANS (one directory per photo, made by `portrait-service plan PHOTO --out PLANS/NAME`) and prints
one markdown row per plan: ink, strokes, trajectory, lower bound, stop-and-go, ratio, deviation.

usage: tools/drawing_time.py ROBOT_AGENT_BINARY PLANS OUT
"""
import json
import pathlib
import subprocess
import sys


def main() -> None:
    binary, plans, out = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
    print("| plan | ink | strokes | trajectory | lower bound | stop-and-go | s&g / traj | traj / bound | max / RMS deviation | planning |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for plan in sorted(plans.glob("*/plan.json")):
        name = plan.parent.name
        dest = out / name
        subprocess.run([binary, "plan", str(plan), "--out", str(dest)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t = json.loads((dest / "trajectory.json").read_text())
        p = json.loads(plan.read_text())
        ink = sum(
            ((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5
            for s in p["strokes"] for a, b in zip(s, s[1:])
        )
        dev = "—"
        if "deviation_max_mm" in t:
            dev = f"{t['deviation_max_mm']:.3f} / {t['deviation_rms_mm']:.3f} mm"
        d, lb, sg = t["duration_s"], t["lower_bound_s"], t["stop_and_go_s"]
        print(f"| {name} | {ink:.0f} mm | {len(p['strokes'])} | {d:.1f} s | {lb:.1f} s | {sg:.1f} s "
              f"| {sg / d:.2f}× | {d / lb:.2f}× | {dev} | {t['planning_ms']:.1f} ms |")


if __name__ == "__main__":
    main()
