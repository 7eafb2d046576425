#!/usr/bin/env python3
"""Where a drawing's time goes between strokes, for docs/benchmarks.md: reads the
trajectory.json files that `robot-agent plan` wrote (one directory per photo under OUT, as
tools/drawing_time.py leaves them) and splits each drawing by the pen-down flag of its samples:
the move from home to the first touch, the move after the last lift, the time in the air between
strokes, the time under the board surface that is not tracing (gliding on and off, the touch-down
and lift-off arcs) and the tracing itself, with the time per change of stroke.

usage: tools/transitions.py OUT
"""
import json
import pathlib
import sys


def main() -> None:
    out = pathlib.Path(sys.argv[1])
    print("| photo | drawing | home → first touch | after the last lift | in the air between strokes "
          "| on and off the board, not tracing | tracing | changes of stroke | per change |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in sorted(out.glob("*/trajectory.json")):
        t = json.loads(path.read_text())
        down, dt = t["pen_down"], t["dt_s"]
        first = down.index(True)
        last = len(down) - 1 - down[::-1].index(True)
        start, end = first * dt, (len(down) - 1 - last) * dt
        under = sum(down) * dt
        air = t["duration_s"] - start - end - under
        trace = t["pen_down_s"]
        ends = under - trace
        changes = len(t["stroke_spans"]) - 1
        per = (air + ends) / changes if changes else float("nan")
        print(f"| {path.parent.name} | {t['duration_s']:.1f} s | {start:.2f} s | {end:.2f} s "
              f"| {air:.2f} s | {ends:.2f} s | {trace:.2f} s | {changes} | {per:.3f} s |")


if __name__ == "__main__":
    main()
