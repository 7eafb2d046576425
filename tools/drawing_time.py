#!/usr/bin/env python3
"""Drawing-time table for docs/benchmarks.md: runs `robot-agent plan` on every plan.json under
PLANS (one directory per photo, made by `portrait-service plan PHOTO --out PLANS/NAME`) and prints
one markdown row per plan: ink, strokes, trajectory, lower bounds, stop-and-go, ratios, deviation
and planning time. With a second binary (BEFORE) each figure reads "before → after"; both are run
on the same plans in the same run, alternating, so a noisy machine affects both alike.

usage: tools/drawing_time.py ROBOT_AGENT_BINARY PLANS OUT [BEFORE_BINARY]
"""
import json
import pathlib
import subprocess
import sys


def run(binary: str, plan: pathlib.Path, dest: pathlib.Path) -> dict:
    subprocess.run([binary, "plan", str(plan), "--out", str(dest)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.loads((dest / "trajectory.json").read_text())


def ink_mm(plan: dict) -> float:
    return sum(
        ((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5
        for s in plan["strokes"] for a, b in zip(s, s[1:])
    )


def main() -> None:
    binary, plans, out = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
    before = sys.argv[4] if len(sys.argv) > 4 else None
    print("| photo | ink | strokes | trajectory | lower bound (full lift / as planned) "
          "| acceleration-aware bound | honest stop-and-go | s&g / traj "
          "| traj / lower bound (full lift / as planned) | traj / accel bound "
          "| max / RMS deviation | planning |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for plan in sorted(plans.glob("*/plan.json")):
        name = plan.parent.name
        p = json.loads(plan.read_text())
        a = run(binary, plan, out / "after" / name)
        b = run(before, plan, out / "before" / name) if before else None

        def fig(key: str, fmt: str, t: dict = None) -> str:
            now = fmt.format(a[key])
            return f"{fmt.format(b[key])} → **{now}**" if b and key in b else now

        d, sg = a["duration_s"], a["stop_and_go_s"]
        full = a.get("lower_bound_full_lift_s", a["lower_bound_s"])
        lb, ab = a["lower_bound_s"], a.get("accel_bound_s", float("nan"))
        ratio_sg = f"{b['stop_and_go_s'] / b['duration_s']:.2f}× → " if b else ""
        b_full = b.get("lower_bound_full_lift_s", b["lower_bound_s"]) if b else 0.0
        ratio_lb = f"{b['duration_s'] / b_full:.2f}× → " if b else ""
        dev = f"{a['deviation_max_mm']:.3f} / {a['deviation_rms_mm']:.3f} mm"
        print(f"| {name} | {ink_mm(p):.0f} mm | {len(p['strokes'])} | {fig('duration_s', '{:.1f} s')} "
              f"| {full:.1f} / {lb:.1f} s | {ab:.1f} s | {fig('stop_and_go_s', '{:.1f} s')} "
              f"| {ratio_sg}{sg / d:.2f}× | {ratio_lb}{d / full:.2f}× / {d / lb:.2f}× | {d / ab:.2f}× "
              f"| {dev} | {fig('planning_ms', '{:.1f} ms')} |")


if __name__ == "__main__":
    main()
