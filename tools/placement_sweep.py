#!/usr/bin/env python3
"""Drawing time by where the board stands, for docs/benchmarks.md: writes a calibration of the
built-in board (a flat portrait A4 sheet in front of the arm) moved along the arm's x axis and up
or down, runs `robot-agent plan --calibration` on every plan.json under PLANS (one directory per
photo, made by `portrait-service plan PHOTO --out PLANS/NAME`) at each placement, and prints one
line per placement: the total drawing time over the plans, the range of trajectory ÷ the issue's
full-lift bound and of honest stop-and-go ÷ trajectory, and the IK branch the agent chose. A
placement the agent refuses (out of reach, too near a singularity) prints the agent's reason.

usage: tools/placement_sweep.py ROBOT_AGENT_BINARY PLANS OUT [DX_M,... [DZ_M,...]]
  DX_M: how far the sheet moves away from the base (m; default 0,0.15,0.2,0.25)
  DZ_M: how far it moves up (m; default -0.3,-0.2,-0.15,0)
"""
import json
import pathlib
import subprocess
import sys

# The built-in ARM-95 board (services/robot-agent/src/motion/config.rs, `default_board`).
NEAR_M, FAR_M, HALF_WIDTH_M = 0.300, 0.597, 0.105


def calibration(dx: float, dz: float) -> str:
    near, far, w = NEAR_M + dx, FAR_M + dx, HALF_WIDTH_M
    return (
        f"top_left = [{far}, {w}, {dz}]\ntop_right = [{far}, {-w}, {dz}]\n"
        f"bottom_right = [{near}, {-w}, {dz}]\nbottom_left = [{near}, {w}, {dz}]\n"
        "canvas_width_mm = 210.0\ncanvas_height_mm = 297.0\nlift_mm = 25.0\npress_mm = 3.0\n"
    )


def floats(arg: str) -> list[float]:
    return [float(v) for v in arg.split(",")]


def main() -> None:
    binary, plans, out = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
    dxs = floats(sys.argv[4]) if len(sys.argv) > 4 else [0.0, 0.15, 0.2, 0.25]
    dzs = floats(sys.argv[5]) if len(sys.argv) > 5 else [-0.3, -0.2, -0.15, 0.0]
    paths = sorted(plans.glob("*/plan.json"))
    if not paths:
        sys.exit(f"no */plan.json under {plans}")
    for dx in dxs:
        for dz in dzs:
            name = f"dx{dx:+.3f}_dz{dz:+.3f}"
            cal = out / f"{name}.toml"
            cal.parent.mkdir(parents=True, exist_ok=True)
            cal.write_text(calibration(dx, dz))
            total, ratio, sng, branch, refused = 0.0, [], [], None, None
            for plan in paths:
                dest = out / name / plan.parent.name
                run = subprocess.run(
                    [binary, "plan", str(plan), "--out", str(dest), "--calibration", str(cal)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                if run.returncode != 0:
                    lines = run.stderr.strip().splitlines() or ["(no message)"]
                    refused = f"{plan.parent.name}: {lines[-1][:160]}"
                    break
                t = json.loads((dest / "trajectory.json").read_text())
                total += t["duration_s"]
                ratio.append(t["duration_s"] / t["lower_bound_full_lift_s"])
                sng.append(t["stop_and_go_s"] / t["duration_s"])
                branch = t["branch"]
            if refused:
                print(f"{dx:+.3f} m out, {dz:+.3f} m up: refused ({refused})", flush=True)
            else:
                print(
                    f"{dx:+.3f} m out, {dz:+.3f} m up: {total:.1f} s over {len(paths)} plans, "
                    f"÷ bound {min(ratio):.2f}–{max(ratio):.2f}×, "
                    f"stop-and-go {min(sng):.2f}–{max(sng):.2f}×, branch {branch}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
