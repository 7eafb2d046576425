"""Drives a Motorcortex controller (our mock in the tests) with the vendor's own Python client:
login, parameter tree, get and set, and a group subscription of at least N frames.
Prints one JSON line with what it observed; exits non-zero on the first failure."""

import argparse
import json
import sys
import threading
import time

import motorcortex

p = argparse.ArgumentParser()
p.add_argument("url")
p.add_argument("--login", default="")
p.add_argument("--password", default="")
p.add_argument("--certificate")
p.add_argument("--frames", type=int, default=100)
p.add_argument("--expect-login-failure", action="store_true")
p.add_argument("--robot-control", action="store_true", help="also drive the state machine with robot_control")
p.add_argument("--reconnect-check", action="store_true",
               help="after the frames, print READY, wait for a stdin line (the controller dropped us), expect frames again")
a = p.parse_args()

JOINTS = "root/ManipulatorControl/jointPositionsActual"
STATE = "root/Logic/state"
DUMMY = "root/Control/dummyDouble"
ARRAY = "root/Control/dummyInt"
NEEDED = [JOINTS, STATE, "root/Logic/stateCommand", "root/Logic/modeCommand",
          "root/MotionInterpreter/interpreterCommand", "root/ManipulatorControl/hostInJointVelocity"]


def fail(msg):
    print(json.dumps({"ok": False, "error": msg}))
    sys.exit(1)


types = motorcortex.MessageTypes()
tree = motorcortex.ParameterTree()
kw = dict(login=a.login, password=a.password, timeout_ms=5000, recv_timeout_ms=5000)
if a.certificate:
    kw["certificate"] = a.certificate
try:
    req, sub = motorcortex.connect(a.url, types, tree, reconnect=a.reconnect_check, **kw)
except Exception as e:  # the vendor raises its own exception types
    if a.expect_login_failure:
        print(json.dumps({"ok": True, "login_refused": type(e).__name__}))
        sys.exit(0)
    fail("connect: %s: %s" % (type(e).__name__, e))
if a.expect_login_failure:
    fail("login with a wrong password was accepted")

out = {"ok": True, "vendor_version": getattr(motorcortex, "__version__", "?")}
params = tree.getParameterTree()
out["tree_size"] = len(params)
missing = [x for x in NEEDED if tree.getInfo(x) is None]
if missing:
    fail("tree lacks %s" % missing)

st = req.setParameter(DUMMY, 1.25).get()
if st is None or st.status != types.getNamespace("motorcortex").OK:
    fail("set dummyDouble: %s" % st)
got = req.getParameter(DUMMY).get()
if got is None or list(got.value) != [1.25]:
    fail("get dummyDouble: %s" % (got,))
out["get_after_set"] = list(got.value)

st = req.setParameter(ARRAY, [7, -8, 9, 10]).get()
if st is None or st.status != 0:
    fail("set dummyInt: %s" % st)
lst = req.getParameterList([ARRAY, STATE]).get()
if lst is None or list(lst.params[0].value) != [7, -8, 9, 10]:
    fail("getParameterList: %s" % (lst,))
out["state"] = list(lst.params[1].value)

st = req.setParameter(JOINTS, [0, 0, 0, 0, 0, 0]).get()
out["set_output_refused"] = st is not None and st.status != 0

frames = []
done = threading.Event()


def on_frame(values):
    frames.append((values[0].timestamp, list(values[0].value), list(values[1].value)))
    if len(frames) >= a.frames:
        done.set()


subscription = sub.subscribe([JOINTS, STATE], "interop", frq_divider=10)
if subscription.get(timeout_ms=5000) is None:
    fail("subscribe did not complete")
subscription.notify(on_frame)
t0 = time.time()
if not done.wait(30):
    fail("only %d frames in 30 s" % len(frames))
elapsed = time.time() - t0
out["frames"] = len(frames)
out["frames_per_s"] = round(len(frames) / elapsed, 1)
out["joints_len"] = len(frames[-1][1])
stamps = [f[0] for f in frames]
out["timestamps_increase"] = all(stamps[i] < stamps[i + 1] for i in range(len(stamps) - 1))
if a.reconnect_check:
    print("READY", flush=True)
    sys.stdin.readline()
    before = len(frames)
    t1 = time.time()
    while len(frames) < before + 50:
        if time.time() - t1 > 30:
            fail("no frames after the reconnect (%d)" % (len(frames) - before))
        time.sleep(0.05)
    out["frames_after_reconnect"] = len(frames) - before
    got = req.getParameter(DUMMY).get(timeout_ms=5000)
    out["get_after_reconnect"] = list(got.value) if got is not None else None

token = req.getSessionToken().get()
out["session_token"] = bool(token is not None and token.status == 0 and token.token)

if a.robot_control:
    from robot_control.robot_command import RobotCommand
    rc = RobotCommand(req, types)
    if not rc.engage():
        fail("engage")
    q0 = list(req.getParameter(JOINTS).get().value)
    target = [q0[0] + 0.05] + q0[1:]
    if not rc.moveToPoint(target, v_max=0.5, a_max=1.0):
        fail("moveToPoint")
    q1 = list(req.getParameter(JOINTS).get().value)
    out["move_to_point_error"] = max(abs(x - y) for x, y in zip(q1, target))
    from robot_control.motion_program import MotionProgram, Waypoint
    prog = MotionProgram(req, types)
    prog.addMoveJ([Waypoint(q1), Waypoint(q0)], rotational_velocity=1.0, rotational_acceleration=2.0)
    reply = prog.send("interop").get()
    out["motion_program_status"] = getattr(reply, "status", None)
    req.setParameter("root/Logic/stateCommand", 20).get()
    out["state_after_estop"] = req.getParameter(STATE).get().value[0]
    out["acknowledged"] = rc.acknowledge(timeout_s=5)
    out["state_after_ack"] = req.getParameter(STATE).get().value[0]

sub.close()
req.close()
print(json.dumps(out))
