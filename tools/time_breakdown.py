#!/usr/bin/env python3
"""Where a drawing's time goes, for docs/benchmarks.md: runs `robot-agent plan` with the
planner's debug log on every plan.json under PLANS and prints one markdown row per plan from its
"time breakdown" event: time tracing strokes, lowering (incl. the touch-down ramp), lifting
(incl. the lift-off ramp) and travelling, each with the time the same grid would take at the
maximum velocity curve (the limits' speed without the ramps between them), the stops, and the
acceleration-aware bound's share of strokes and of moves between them. With a second binary
(BEFORE) each figure reads "before → after", both run on the same plans in the same run.

usage: tools/time_breakdown.py ROBOT_AGENT_BINARY PLANS OUT [BEFORE_BINARY]
"""
import os
import pathlib
import re
import subprocess
import sys

ANSI = re.compile(r"\x1b\[[0-9;]*m")


def run(binary: str, plan: pathlib.Path, dest: pathlib.Path) -> dict:
    env = dict(os.environ, RUST_LOG="robot_agent=debug", NO_COLOR="1")
    out = subprocess.run([binary, "plan", str(plan), "--out", str(dest)], check=True, env=env,
                         capture_output=True, text=True)
    for line in (out.stdout + out.stderr).splitlines():
        line = ANSI.sub("", line)
        if "time breakdown" in line:
            return {k: float(v) for k, v in re.findall(r"(\w+)=([0-9.eE+-]+)", line)}
    raise SystemExit(f"{binary}: no time breakdown for {plan} (built before it was logged?)")


def main() -> None:
    binary, plans, out = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
    before = sys.argv[4] if len(sys.argv) > 4 else None
    print("| photo | tracing (at the velocity curve) | lowering | lifting | travel "
          "| moves total | accel-aware bound: strokes / moves | stops |")
    print("|---|---|---|---|---|---|---|---|")
    for plan in sorted(plans.glob("*/plan.json")):
        name = plan.parent.name
        a = run(binary, plan, out / "after" / name)
        b = run(before, plan, out / "before" / name) if before else None

        def fig(key: str) -> str:
            now = f"{a[key]:.1f}"
            return f"{b[key]:.1f} → **{now}**" if b else now

        def moves(d: dict) -> float:
            return d["lower_s"] + d["lift_s"] + d["travel_s"]

        mv = f"{moves(b):.1f} → **{moves(a):.1f}**" if b else f"{moves(a):.1f}"
        print(f"| {name} | {fig('trace_s')} s ({fig('trace_mvc_s')} s) | {fig('lower_s')} s "
              f"| {fig('lift_s')} s | {fig('travel_s')} s | {mv} s "
              f"| {a['accel_bound_trace_s']:.1f} / {a['accel_bound_moves_s']:.1f} s "
              f"| {int(a['stops'])} ({int(a['stops_down'])} on the board) |")


if __name__ == "__main__":
    main()
