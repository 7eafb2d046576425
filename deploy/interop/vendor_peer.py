"""An independent Motorcortex peer for testing OUR Rust client: a pynng (real NNG) rep0 server
and pub0 publisher that frame messages with the vendor's compiled protobuf definitions
(motorcortex_pb2) and the vendor's own type-hash table. Nothing in it comes from our code.

Prints one JSON line {"req_port", "sub_port"} once listening, then serves until stdin closes."""

import argparse
import json
import os
import socket
import struct
import sys
import threading
import time

import pynng
import motorcortex
from motorcortex import motorcortex_pb2 as pb

p = argparse.ArgumentParser()
p.add_argument("--scheme", default="tcp", choices=["tcp", "ws", "tls+tcp", "wss"])
p.add_argument("--tls-cert", help="PEM certificate for TLS schemes")
p.add_argument("--tls-key", help="PEM private key for TLS schemes")
p.add_argument("--login", default="peer")
p.add_argument("--password", default="peer-password")
p.add_argument("--rate", type=float, default=1000.0)
a = p.parse_args()

table = json.load(open(os.path.join(os.path.dirname(motorcortex.__file__), "motorcortex_hash.json")))
HASH = {e["type"].split(".")[-1]: int(e["hash"], 16) for e in table}
BY_HASH = {v: k for k, v in HASH.items()}

DOUBLE, INT32, BOOL = 0x102, 5, 9
PARAMS = [
    ("root/Logic/state", INT32, 4, 1, pb.OUTPUT, struct.pack("<i", 4)),
    ("root/Logic/stateCommand", INT32, 4, 1, pb.PARAMETER, struct.pack("<i", -1)),
    ("root/ManipulatorControl/jointPositionsActual", DOUBLE, 8, 6, pb.OUTPUT, struct.pack("<6d", *([0.1] * 6))),
    ("root/ManipulatorControl/hostInJointVelocity", DOUBLE, 8, 6, pb.INPUT, struct.pack("<6d", *([0.0] * 6))),
    ("root/Control/flag", BOOL, 1, 1, pb.PARAMETER, b"\x00"),
]
values = {path: val for path, _, _, _, _, val in PARAMS}
infos = {}
for i, (path, dt, size, n, kind, _) in enumerate(PARAMS):
    info = pb.ParameterInfo(id=i + 1, data_type=dt, data_size=size, number_of_elements=n, flags=0,
                            permissions=0o666, param_type=kind, group_id=pb.OPERATOR, unit=0, path=path)
    infos[path] = info
TREE_HASH = 0x5EED1234
groups = {}
next_group = [1]
lock = threading.Lock()
logged_in = [False]


def frame(msg):
    return struct.pack("<I", HASH[type(msg).__name__]) + msg.SerializeToString()


def status(code):
    return frame(pb.StatusMsg(status=code))


def handle(data):
    h = struct.unpack("<I", data[:4])[0]
    name = BY_HASH.get(h)
    body = data[4:]
    if name is None:
        return status(pb.FAILED_TO_DECODE)
    msg = getattr(pb, name)()
    msg.ParseFromString(body)
    if name == "LoginMsg":
        logged_in[0] = msg.login == a.login and msg.password == a.password
        return status(pb.OK if logged_in[0] else pb.WRONG_PASSWORD)
    if name == "GetSubCookieMsg":
        return frame(pb.SubCookieMsg(cookie="", status=pb.FAILED))
    if not logged_in[0]:
        return status(pb.USER_NOT_LOGGED_IN)
    if name == "GetParameterTreeHashMsg":
        return frame(pb.ParameterTreeHashMsg(hash=TREE_HASH, status=pb.OK))
    if name == "GetParameterTreeCompressedMsg":
        # Like a 2.36.1-2.38 engine: the compressed tree exists but fails.
        return frame(pb.CompressedParameterTreeMsg(compressed=b"", uncompressed_size=0, hash=TREE_HASH, status=pb.FAILED))
    if name == "GetParameterTreeMsg":
        return frame(pb.ParameterTreeMsg(params=list(infos.values()), hash=TREE_HASH, status=pb.OK))
    if name == "GetSessionTokenMsg":
        return frame(pb.SessionTokenMsg(token="peer-token", status=pb.OK))
    if name == "GetParameterMsg":
        return frame(get_one(msg.path))
    if name == "GetParameterListMsg":
        return frame(pb.ParameterListMsg(params=[get_one(g.path) for g in msg.params], status=pb.OK))
    if name == "SetParameterMsg":
        return status(set_one(msg.path, msg.value))
    if name == "SetParameterListMsg":
        codes = [set_one(s.path, s.value) for s in msg.params]
        return status(next((c for c in codes if c != pb.OK), pb.OK))
    if name == "CreateGroupMsg":
        if any(x not in infos for x in msg.paths):
            return frame(pb.GroupStatusMsg(id=0, alias=msg.alias, status=pb.WRONG_PARAMETER_PATH))
        gps, off = [], 0
        for k, path in enumerate(msg.paths):
            info = infos[path]
            size = info.data_size * info.number_of_elements
            gps.append(pb.GroupParameterInfo(index=k, offset=off, size=size, info=info, status=pb.OK))
            off += size
        with lock:
            gid = next_group[0]
            next_group[0] += 1
            groups[msg.alias] = (gid, max(1, msg.frq_divider), list(msg.paths))
        return frame(pb.GroupStatusMsg(id=gid, alias=msg.alias, params=gps, status=pb.OK))
    if name == "RemoveGroupMsg":
        with lock:
            ok = groups.pop(msg.alias, None) is not None
        return status(pb.OK if ok else pb.FAILED)
    if name == "LogoutMsg":
        logged_in[0] = False
        return status(pb.OK)
    return status(pb.FAILED)


def get_one(path):
    if path not in infos:
        return pb.ParameterMsg(value=b"", status=pb.WRONG_PARAMETER_PATH)
    return pb.ParameterMsg(value=values[path], info=infos[path], status=pb.OK)


def set_one(path, value):
    info = infos.get(path)
    if info is None:
        return pb.WRONG_PARAMETER_PATH
    if info.param_type == pb.OUTPUT:
        return pb.PERMISSION_DENIED
    if len(value) != info.data_size * info.number_of_elements:
        return pb.FAILED
    values[path] = bytes(value)
    return pb.OK


tls = None
if a.scheme in ("tls+tcp", "wss"):
    # NNG's TLS engine (mbedTLS), as the controller's own stack.
    tls = pynng.TLSConfig(pynng.TLSConfig.MODE_SERVER,
                          own_cert_string=open(a.tls_cert).read(),
                          own_key_string=open(a.tls_key).read())
rep = pynng.Rep0(tls_config=tls) if tls else pynng.Rep0()
pub = pynng.Pub0(tls_config=tls) if tls else pynng.Pub0()
rl = rep.listen("%s://127.0.0.1:0" % a.scheme)
pl = pub.listen("%s://127.0.0.1:0" % a.scheme)
# pynng reports the port in network byte order.
print(json.dumps({"req_port": socket.ntohs(rl.local_address.port),
                  "sub_port": socket.ntohs(pl.local_address.port)}), flush=True)


def serve():
    while True:
        try:
            data = rep.recv()
        except pynng.exceptions.Closed:
            return
        rep.send(handle(data))


def publish():
    cycle = 0
    period = 1.0 / a.rate
    while True:
        time.sleep(period)
        cycle += 1
        t = time.time()
        with lock:
            gs = list(groups.values())
        for gid, div, paths in gs:
            if cycle % div:
                continue
            payload = struct.pack("<I", gid)[:3] + b"\x01" + struct.pack("<QQ", int(t), int((t % 1) * 1e9))
            payload += b"".join(values[x] for x in paths)
            try:
                pub.send(payload)
            except pynng.exceptions.Closed:
                return


threading.Thread(target=serve, daemon=True).start()
threading.Thread(target=publish, daemon=True).start()
sys.stdin.read()
# Closing TLS sockets while their threads still run trips an assertion inside nng 1.11 at
# shutdown; the peer's work is done, so leave without closing.
os._exit(0)
