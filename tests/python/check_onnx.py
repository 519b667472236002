"""Checks an ONNX model exported by `eeac export --format onnx`.

usage: check_onnx.py check MODEL.onnx OBS_DIM [STATE_DIM]
       check_onnx.py run MODEL.onnx TRACE.csv [TOLERANCE]

`check` runs `onnx.checker.check_model` with shape inference (full_check),
and checks the interface eeac documents: one input `obs` float[N, OBS_DIM],
one output `duty` float[N, 4], opset 13 of the default domain, only the
operators Sub, Mul, Clip, Gemm, Tanh and Sigmoid, and the checkpoint's
metadata (step, run id, tensor digest). With STATE_DIM, the model is a
recurrent policy's: it also takes `h_in` and gives `h_out`, float[N,
STATE_DIM], through one GRU node with linear_before_reset = 1 (and the
Unsqueeze and Squeeze around it), and its metadata gives the state's size.

`run` feeds the observations of an `eeac eval --trace` CSV (columns obs0,
obs1, ...; as many as the model takes, so a run's critic-only inputs at the
end are left out) through onnxruntime in one batch and compares the duties with the
trace's commanded actions (action1..action4, clipped to [0, 1] as the
environment clips them; a sigmoid policy's are inside already). A recurrent
model (one with an input `h_in`) runs one step at a time instead, each
step's `h_out` fed back as the next step's `h_in`, from zeros at the first
step of each episode (where the trace's time t_s starts again). It prints
the maximum difference and exits non-zero if it exceeds TOLERANCE (1e-5).
"""

import csv
import sys

import numpy as np
import onnx
import onnxruntime as ort

ALLOWED_OPS = {"Sub", "Mul", "Clip", "Gemm", "Tanh", "Sigmoid"}
RECURRENT_OPS = {"GRU", "Unsqueeze", "Squeeze"}


def check(path: str, obs_dim: int, state_dim: int = 0) -> int:
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    graph = model.graph

    def dims(value):
        return [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]

    inputs, outputs = ["obs"], ["duty"]
    if state_dim:
        inputs, outputs = ["obs", "h_in"], ["duty", "h_out"]
    assert [i.name for i in graph.input] == inputs, graph.input
    assert [o.name for o in graph.output] == outputs, graph.output
    for value in list(graph.input) + list(graph.output):
        assert value.type.tensor_type.elem_type == onnx.TensorProto.FLOAT, value
    assert dims(graph.input[0]) == ["N", obs_dim], dims(graph.input[0])
    assert dims(graph.output[0]) == ["N", 4], dims(graph.output[0])
    opsets = {o.domain: o.version for o in model.opset_import}
    assert opsets == {"": 13}, opsets
    ops = {n.op_type for n in graph.node}
    meta = {p.key: p.value for p in model.metadata_props}
    if state_dim:
        assert dims(graph.input[1]) == ["N", state_dim], dims(graph.input[1])
        assert dims(graph.output[1]) == ["N", state_dim], dims(graph.output[1])
        assert RECURRENT_OPS <= ops, ops
        (gru,) = [n for n in graph.node if n.op_type == "GRU"]
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in gru.attribute}
        assert attrs == {"hidden_size": state_dim, "linear_before_reset": 1}, attrs
        assert meta.get("eeac.state_dim") == str(state_dim), meta.get("eeac.state_dim")
        assert meta.get("eeac.state_layout"), sorted(meta)
        ops -= RECURRENT_OPS
    assert ops <= ALLOWED_OPS, ops - ALLOWED_OPS
    for key in ["eeac.step", "eeac.run_id", "eeac.tensors_sha256", "eeac.obs_layout"]:
        assert meta.get(key), f"metadata {key} missing: {sorted(meta)}"
    assert len(meta["eeac.tensors_sha256"]) == 64, meta["eeac.tensors_sha256"]
    ops = {n.op_type for n in graph.node}
    print(
        f"onnx.checker: ok (IR {model.ir_version}, opset 13, ops {sorted(ops)}, "
        f"step {meta['eeac.step']}, run {meta['eeac.run_id']})"
    )
    return 0


def run(path: str, trace: str, tolerance: float) -> int:
    with open(trace, newline="") as f:
        rows = list(csv.DictReader(f))
    obs_cols = sorted((c for c in rows[0] if c.startswith("obs")), key=lambda c: int(c[3:]))
    # float32 from the shortest decimal form eeac wrote: the exact inputs.
    obs = np.array([[float(r[c]) for c in obs_cols] for r in rows], dtype=np.float32)
    want = np.array([[float(r[f"action{k}"]) for k in range(1, 5)] for r in rows])
    want = np.clip(want, 0.0, 1.0)
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    # A run's critic-only inputs (the last trace columns) are not the model's.
    width = session.get_inputs()[0].shape[1]
    assert width <= obs.shape[1], (width, obs.shape)
    obs = obs[:, :width]
    state = [i for i in session.get_inputs() if i.name == "h_in"]
    if state:
        # One step at a time, the state carried over and zeroed where an
        # episode starts (its time goes back).
        t_s = [float(r["t_s"]) for r in rows]
        h = np.zeros((1, state[0].shape[1]), dtype=np.float32)
        duties = []
        for i in range(len(obs)):
            if i > 0 and t_s[i] <= t_s[i - 1]:
                h = np.zeros_like(h)
            duty, h = session.run(["duty", "h_out"], {"obs": obs[i : i + 1], "h_in": h})
            duties.append(duty[0])
        got = np.array(duties, dtype=np.float32)
    else:
        (got,) = session.run(["duty"], {"obs": obs})
    assert got.shape == want.shape and got.dtype == np.float32, (got.shape, got.dtype)
    err = float(np.max(np.abs(got.astype(np.float64) - want)))
    print(
        f"onnxruntime {ort.__version__}: {len(obs)} observations of {obs.shape[1]} values, "
        f"max |onnx - eeac| = {err:.3g} (tolerance {tolerance:g})"
    )
    return 0 if err <= tolerance else 1


def main() -> int:
    mode = sys.argv[1]
    if mode == "check":
        state_dim = int(sys.argv[4]) if len(sys.argv) > 4 else 0
        return check(sys.argv[2], int(sys.argv[3]), state_dim)
    if mode == "run":
        tolerance = float(sys.argv[4]) if len(sys.argv) > 4 else 1e-5
        return run(sys.argv[2], sys.argv[3], tolerance)
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
