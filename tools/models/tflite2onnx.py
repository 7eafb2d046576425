#!/usr/bin/env python3
"""Converts the MediaPipe TFLite models the portrait service uses to ONNX for OpenCV's dnn module.

Only the operators these models contain are handled (float16 weights dequantised at conversion
time). Activations are laid out NCHW, as OpenCV expects; 4-D outputs are transposed back to the
TFLite (NHWC) layout so their meaning does not change. Inputs are NCHW float32 in [0, 1] or
[-1, 1] exactly as the TFLite model expects, only transposed.

usage: tflite2onnx.py IN.tflite OUT.onnx
"""
import sys

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper

OPS = {v: k for k, v in tflite.BuiltinOperator.__dict__.items() if not k.startswith("_")}
NP = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}


class Converter:
    def __init__(self, model):
        self.m = model
        self.g = model.Subgraphs(0)
        self.nodes = []
        self.inits = []
        self.consts = {}  # tensor index -> numpy (after dequantisation)
        self.layout = {}  # tensor index -> "nchw" | "plain"
        self.n = 0

    def tname(self, i):
        return self.g.Tensors(i).Name().decode() + f"__{i}"

    def uniq(self, base):
        self.n += 1
        return f"{base}__x{self.n}"

    def shape(self, i):
        return self.g.Tensors(i).ShapeAsNumpy().tolist()

    def const(self, i):
        if i in self.consts:
            return self.consts[i]
        t = self.g.Tensors(i)
        buf = self.m.Buffers(t.Buffer())
        if buf.DataLength() == 0:
            return None
        a = np.frombuffer(buf.DataAsNumpy().tobytes(), dtype=NP[t.Type()]).reshape(self.shape(i))
        self.consts[i] = a
        return a

    def add_init(self, arr, base):
        name = self.uniq(base)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    def node(self, op, ins, outs, **attrs):
        self.nodes.append(helper.make_node(op, ins, outs, name=self.uniq(op), **attrs))

    def nchw(self, i):
        """Name of tensor i in NCHW layout (4-D activations), transposing when needed."""
        c = self.const(i)
        if c is not None:
            if c.ndim == 4:
                c = c.transpose(0, 3, 1, 2)
            return self.add_init(c.astype(np.float32), "c")
        if self.layout[i] == "nchw":
            return self.tname(i)
        out = self.uniq("to_nchw")
        self.node("Transpose", [self.tname(i)], [out], perm=[0, 3, 1, 2])
        return out

    def plain(self, i):
        """Name of tensor i in TFLite's own layout."""
        c = self.const(i)
        if c is not None:
            return self.add_init(c.astype(np.float32), "c")
        if self.layout[i] == "plain":
            return self.tname(i)
        out = self.uniq("to_nhwc")
        self.node("Transpose", [self.tname(i)], [out], perm=[0, 2, 3, 1])
        return out

    def act(self, out_name, fused, final):
        # Fused activation after an op whose raw result is `out_name`.
        if fused == 0:
            self.node("Identity", [out_name], [final])
        elif fused == 1:
            self.node("Relu", [out_name], [final])
        elif fused == 3:
            raise ValueError("RELU6 is not used by these models")
        else:
            raise ValueError(f"fused activation {fused}")

    @staticmethod
    def same_pads(in_hw, k, s, d=(1, 1)):
        pads_b, pads_e = [], []
        for n, kk, ss, dd in zip(in_hw, k, s, d):
            eff = (kk - 1) * dd + 1
            out = -(-n // ss)
            total = max((out - 1) * ss + eff - n, 0)
            pads_b.append(total // 2)
            pads_e.append(total - total // 2)
        return pads_b + pads_e

    def opts(self, op, cls):
        o = cls()
        t = op.BuiltinOptions()
        o.Init(t.Bytes, t.Pos)
        return o

    def convert(self):
        g = self.g
        inputs, outputs = [], []
        for k in range(g.InputsLength()):
            i = g.Inputs(k)
            s = self.shape(i)
            name = self.tname(i)
            inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [s[0], s[3], s[1], s[2]]))
            self.layout[i] = "nchw"
        for k in range(g.OperatorsLength()):
            op = g.Operators(k)
            oc = self.m.OperatorCodes(op.OpcodeIndex())
            name = OPS[max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode())]
            ins = [op.Inputs(j) for j in range(op.InputsLength())]
            out = op.Outputs(0)
            self.op(name, op, oc, ins, out)
        for k in range(g.OutputsLength()):
            i = g.Outputs(k)
            nm = self.plain(i)
            final = self.g.Tensors(i).Name().decode()
            self.node("Identity", [nm], [final])
            outputs.append(helper.make_tensor_value_info(final, TensorProto.FLOAT, self.shape(i)))
        graph = helper.make_graph(self.nodes, "model", inputs, outputs, self.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])
        model.ir_version = 6
        onnx.checker.check_model(model)
        return model

    def op(self, name, op, oc, ins, out):
        o = self.tname(out)
        if name == "DEQUANTIZE":
            self.consts[out] = self.const(ins[0]).astype(np.float32)
            return
        self.layout[out] = "nchw" if len(self.shape(out)) == 4 else "plain"
        if name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            x, w, b = ins[0], self.const(ins[1]), self.const(ins[2]) if len(ins) > 2 and ins[2] >= 0 else None
            if name == "CONV_2D":
                p = self.opts(op, tflite.Conv2DOptions)
                wt = w.transpose(0, 3, 1, 2)
                group = 1
            else:
                p = self.opts(op, tflite.DepthwiseConv2DOptions)
                cin = self.shape(x)[3]
                wt = w.transpose(3, 0, 1, 2)  # [1,kh,kw,C*m] -> [C*m,1,kh,kw]
                group = cin
            kh, kw = w.shape[1], w.shape[2]
            s = (p.StrideH(), p.StrideW())
            d = (p.DilationHFactor(), p.DilationWFactor())
            ih, iw = self.shape(x)[1:3]
            pads = self.same_pads((ih, iw), (kh, kw), s, d) if p.Padding() == 0 else [0, 0, 0, 0]
            cins = [self.nchw(x), self.add_init(wt.astype(np.float32), "w")]
            if b is not None:
                cins.append(self.add_init(b.astype(np.float32), "b"))
            raw = self.uniq("conv")
            self.node("Conv", cins, [raw], kernel_shape=[kh, kw], strides=list(s), dilations=list(d),
                      pads=pads, group=group)
            self.act(raw, p.FusedActivationFunction(), o)
        elif name == "CUSTOM" and oc.CustomCode() == b"Convolution2DTransposeBias":
            x, w, b = ins
            opts = np.frombuffer(bytes(op.CustomOptionsAsNumpy().tolist()), np.int32)
            padding, sw, sh = opts.tolist()
            w = self.const(w)  # [O, kh, kw, I]
            kh, kw = w.shape[1], w.shape[2]
            ih, iw = self.shape(x)[1:3]
            oh, ow = self.shape(out)[1:3]
            pads = [0, 0, 0, 0]
            if padding == 1:  # SAME: the output is in * stride
                th, tw = max(kh - sh, 0), max(kw - sw, 0)
                pads = [th // 2, tw // 2, th - th // 2, tw - tw // 2]
            assert (ih - 1) * sh + kh - pads[0] - pads[2] == oh
            self.node("ConvTranspose",
                      [self.nchw(x), self.add_init(w.transpose(3, 0, 1, 2).astype(np.float32), "w"),
                       self.add_init(self.const(b).astype(np.float32).reshape(-1), "b")],
                      [o], kernel_shape=[kh, kw], strides=[sh, sw], pads=pads)
        elif name in ("ADD", "MUL"):
            p = self.opts(op, tflite.AddOptions if name == "ADD" else tflite.MulOptions)
            a, b = ins
            raw = self.uniq(name.lower())
            conv = self.nchw if self.layout[out] == "nchw" else self.plain
            self.node("Add" if name == "ADD" else "Mul", [conv(a), conv(b)], [raw])
            self.act(raw, p.FusedActivationFunction(), o)
        elif name in ("RELU", "LOGISTIC"):
            conv = self.nchw if self.layout[out] == "nchw" else self.plain
            self.node("Relu" if name == "RELU" else "Sigmoid", [conv(ins[0])], [o])
        elif name == "HARD_SWISH":
            # x * relu6(x + 3) / 6 == x * HardSigmoid(x; 1/6, 1/2); OpenCV 4.6 reads only the
            # attribute form of Clip, so the HardSigmoid form is used.
            x = self.nchw(ins[0])
            t = self.uniq("hs")
            self.node("HardSigmoid", [x], [t], alpha=1 / 6, beta=0.5)
            self.node("Mul", [x, t], [o])
        elif name == "PRELU":
            alpha = self.const(ins[1]).astype(np.float32).reshape(-1)
            self.node("PRelu", [self.nchw(ins[0]), self.add_init(alpha.reshape(-1, 1, 1), "alpha")], [o])
        elif name in ("MAX_POOL_2D", "AVERAGE_POOL_2D"):
            p = self.opts(op, tflite.Pool2DOptions)
            ih, iw = self.shape(ins[0])[1:3]
            k = (p.FilterHeight(), p.FilterWidth())
            s = (p.StrideH(), p.StrideW())
            if name == "AVERAGE_POOL_2D" and k == (ih, iw) and self.shape(out)[1:3] == [1, 1]:
                raw = self.uniq("gap")
                self.node("GlobalAveragePool", [self.nchw(ins[0])], [raw])
            else:
                pads = self.same_pads((ih, iw), k, s) if p.Padding() == 0 else [0, 0, 0, 0]
                assert name == "MAX_POOL_2D" or pads == [0, 0, 0, 0], "padded average pool"
                raw = self.uniq("pool")
                self.node("MaxPool" if name == "MAX_POOL_2D" else "AveragePool", [self.nchw(ins[0])], [raw],
                          kernel_shape=list(k), strides=list(s), pads=pads)
            self.act(raw, p.FusedActivationFunction(), o)
        elif name == "PAD":
            pads = self.const(ins[1]).astype(np.int64)  # [4, 2] NHWC
            order = [0, 3, 1, 2]
            onnx_pads = [int(pads[a, 0]) for a in order] + [int(pads[a, 1]) for a in order]
            self.node("Pad", [self.nchw(ins[0]), self.add_init(np.array(onnx_pads, np.int64), "pads")], [o],
                      mode="constant")
        elif name == "RESIZE_BILINEAR":
            p = self.opts(op, tflite.ResizeBilinearOptions)
            size = self.const(ins[1]).tolist()
            n, h, w, c = self.shape(ins[0])
            mode = "align_corners" if p.AlignCorners() else ("half_pixel" if p.HalfPixelCenters() else "asymmetric")
            scales = np.array([1, 1, size[0] / h, size[1] / w], np.float32)
            self.node("Resize", [self.nchw(ins[0]), self.add_init(np.array([], np.float32), "roi"),
                                 self.add_init(scales, "scales")], [o],
                      mode="linear", coordinate_transformation_mode=mode)
        elif name == "RESHAPE":
            shape = self.shape(out)
            self.layout[out] = "plain"
            self.node("Reshape", [self.plain(ins[0]), self.add_init(np.array(shape, np.int64), "shape")], [o])
        elif name == "CONCATENATION":
            p = self.opts(op, tflite.ConcatenationOptions)
            axis = p.Axis()
            rank = len(self.shape(out))
            axis = axis % rank
            if self.layout[out] == "nchw":
                axis = [0, 2, 3, 1][axis]
                parts = [self.nchw(i) for i in ins]
            else:
                parts = [self.plain(i) for i in ins]
            raw = self.uniq("concat")
            self.node("Concat", parts, [raw], axis=axis)
            self.act(raw, p.FusedActivationFunction(), o)
        else:
            raise NotImplementedError(name)


def main():
    src, dst = sys.argv[1], sys.argv[2]
    model = tflite.Model.GetRootAsModel(open(src, "rb").read(), 0)
    onnx.save(Converter(model).convert(), dst)


if __name__ == "__main__":
    main()
