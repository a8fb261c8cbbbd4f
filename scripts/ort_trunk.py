#!/usr/bin/env python3
"""ONNX Runtime peer for `sketchgrasp bench trunk`.

Builds an ONNX graph of the torchvision-style ResNet trunk (conv1..layer3) straight from the
safetensors weights the Rust bench wrote (torchvision names; Conv + BatchNormalization + Relu + Add +
MaxPool, BN left unfolded so that ONNX Runtime does its own fusion), loads the NHWC f32 input the bench
wrote, and then serves timed runs on request so that the caller can interleave them with its own:

    stdin  "run"   -> one inference, answers "ms <wall milliseconds> <process CPU milliseconds>"
    stdin  "quit"  -> writes the last output (NHWC f32, little endian) to --output and exits

It first answers "ready <n_nodes>" once the session is built and warmed up.
"""
import argparse
import re
import sys
import time

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
import onnxruntime as ort
from safetensors.numpy import load_file


def build_graph(w):
    nodes, inits = [], []
    names = set(w)

    def init(name):
        inits.append(numpy_helper.from_array(w[name].astype(np.float32), name))
        return name

    def conv_bn(x, conv, bn, stride, pad, relu):
        wt = w[f"{conv}.weight"]
        k = wt.shape[2]
        y = f"{conv}.out"
        nodes.append(helper.make_node(
            "Conv", [x, init(f"{conv}.weight")], [y], kernel_shape=[k, wt.shape[3]],
            strides=[stride, stride], pads=[pad, pad, pad, pad], name=conv))
        z = f"{bn}.out"
        nodes.append(helper.make_node(
            "BatchNormalization",
            [y] + [init(f"{bn}.{f}") for f in ("weight", "bias", "running_mean", "running_var")],
            [z], epsilon=1e-5, name=bn))
        if relu:
            nodes.append(helper.make_node("Relu", [z], [z + ".relu"]))
            return z + ".relu"
        return z

    x = conv_bn("input", "conv1", "bn1", 2, 3, True)
    nodes.append(helper.make_node("MaxPool", [x], ["pool"], kernel_shape=[3, 3], strides=[2, 2],
                                  pads=[1, 1, 1, 1]))
    x = "pool"
    blocks = sorted({(int(m[1]), int(m[2])) for n in names
                     if (m := re.match(r"layer(\d)\.(\d+)\.", n))})
    for layer, b in blocks:
        p = f"layer{layer}.{b}"
        stride = 2 if (layer > 1 and b == 0) else 1
        bottleneck = f"{p}.conv3.weight" in names
        inp = x
        if bottleneck:
            t = conv_bn(inp, f"{p}.conv1", f"{p}.bn1", 1, 0, True)
            t = conv_bn(t, f"{p}.conv2", f"{p}.bn2", stride, 1, True)
            t = conv_bn(t, f"{p}.conv3", f"{p}.bn3", 1, 0, False)
        else:
            t = conv_bn(inp, f"{p}.conv1", f"{p}.bn1", stride, 1, True)
            t = conv_bn(t, f"{p}.conv2", f"{p}.bn2", 1, 1, False)
        if f"{p}.downsample.0.weight" in names:
            sc = conv_bn(inp, f"{p}.downsample.0", f"{p}.downsample.1", stride, 0, False)
        else:
            sc = inp
        nodes.append(helper.make_node("Add", [t, sc], [f"{p}.add"]))
        nodes.append(helper.make_node("Relu", [f"{p}.add"], [f"{p}.out"]))
        x = f"{p}.out"
    nodes.append(helper.make_node("Identity", [x], ["output"]))
    graph = helper.make_graph(
        nodes, "trunk",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["n", 3, "h", "w"])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["n", "c", "h16", "w16"])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--input", required=True)
    ap.add_argument("--shape", required=True, help="N,H,W,C of the input")
    ap.add_argument("--threads", type=int, required=True)
    ap.add_argument("--output", required=True)
    ap.add_argument("--warmup", type=int, default=1)
    args = ap.parse_args()

    shape = [int(v) for v in args.shape.split(",")]
    x = np.fromfile(args.input, dtype="<f4").reshape(shape).transpose(0, 3, 1, 2).copy()
    model = build_graph(load_file(args.weights))
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    out = None
    for _ in range(args.warmup):
        out = sess.run(["output"], {"input": x})[0]
    print(f"ready {len(model.graph.node)}", flush=True)
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "run":
            t0, c0 = time.perf_counter(), time.process_time()
            out = sess.run(["output"], {"input": x})[0]
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(f"ms {wall * 1e3:.3f} {cpu * 1e3:.3f}", flush=True)
        elif cmd == "quit":
            break
        else:
            print(f"error unknown command {cmd!r}", flush=True)
    if out is None:
        out = sess.run(["output"], {"input": x})[0]
    out.transpose(0, 2, 3, 1).astype("<f4").tofile(args.output)


if __name__ == "__main__":
    main()
