"""Checks an ONNX model exported by `eeac export --format onnx`.

usage: check_onnx.py check MODEL.onnx OBS_DIM [STATE_DIM [PID_STATE_DIM]]
       check_onnx.py run MODEL.onnx TRACE.csv [TOLERANCE]
       check_onnx.py pid MODEL.onnx TRACE.csv PID_DUTY.txt

`check` runs `onnx.checker.check_model` with shape inference (full_check),
and checks the interface eeac documents: one input `obs` float[N, OBS_DIM],
one output `duty` float[N, 4], opset 13 of the default domain, only the
operators Sub, Mul, Clip, Gemm, Tanh and Sigmoid, and the checkpoint's
metadata (step, run id, tensor digest). With STATE_DIM, the model is a
recurrent policy's: it also takes `h_in` and gives `h_out`, float[N,
STATE_DIM], through one GRU node with linear_before_reset = 1 (and the
Unsqueeze and Squeeze around it), and its metadata gives the state's size.
With PID_STATE_DIM (STATE_DIM 0 for a feed-forward network), the model is a
residual policy's: it also takes `target` double[N, 3] and `pid_in`
double[N, PID_STATE_DIM] and gives `pid_out` double[N, PID_STATE_DIM], its
PID's operators are among those of RESIDUAL_OPS, and its metadata describes
the PID and its state.

`run` feeds the observations of an `eeac eval --trace` CSV (columns obs0,
obs1, ...; as many as the model takes, so a run's critic-only inputs at the
end are left out) through onnxruntime in one batch and compares the duties with the
trace's commanded actions (action1..action4, clipped to [0, 1] as the
environment clips them; a sigmoid policy's are inside already). A recurrent
model (one with an input `h_in`) runs one step at a time instead, each
step's `h_out` fed back as the next step's `h_in`, from zeros at the first
step of each episode (where the trace's time t_s starts again). A residual
model (one with an input `pid_in`) runs one step at a time too, with the
trace's target rates (target_roll_rad_s, ...) and its PID's state fed back
the same way; its duty holds the PID's, which the trace's actions (the
network's) do not, so it is compared with the applied duty (applied1..
applied4), which is the commanded duty clipped to [0, 1] when the trace was
made without actuator noise. It prints the maximum difference and exits
non-zero if it exceeds TOLERANCE (1e-5).

`pid` runs a residual model over the trace as `run` does, with the PID's
own duty (the graph's value `pid.duty`, float[N, 4]) made an output too,
and compares it with PID_DUTY.txt (four float32 values a line, one line per
trace row, in their shortest exact decimal form) bit for bit.
"""

import csv
import sys

import numpy as np
import onnx
import onnxruntime as ort

ALLOWED_OPS = {"Sub", "Mul", "Clip", "Gemm", "Tanh", "Sigmoid"}
RECURRENT_OPS = {"GRU", "Unsqueeze", "Squeeze"}
RESIDUAL_OPS = {
    "Slice", "Cast", "Add", "Div", "Neg", "Abs", "Max", "Min", "ReduceMax", "ReduceMin", "Equal", "Greater",
    "GreaterOrEqual", "Less", "LessOrEqual", "Not", "And", "Or", "Where", "Shape", "Expand", "Concat",
}
TARGET_COLUMNS = ["target_roll_rad_s", "target_pitch_rad_s", "target_yaw_rad_s"]


def check(path: str, obs_dim: int, state_dim: int = 0, pid_dim: int = 0) -> int:
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    graph = model.graph

    def dims(value):
        return [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]

    inputs, outputs = ["obs"], ["duty"]
    if state_dim:
        inputs, outputs = ["obs", "h_in"], ["duty", "h_out"]
    pid_values = []
    if pid_dim:
        pid_values = ["target", "pid_in", "pid_out"]
        inputs, outputs = inputs + ["target", "pid_in"], outputs + ["pid_out"]
    assert [i.name for i in graph.input] == inputs, graph.input
    assert [o.name for o in graph.output] == outputs, graph.output
    for value in list(graph.input) + list(graph.output):
        want = onnx.TensorProto.DOUBLE if value.name in pid_values else onnx.TensorProto.FLOAT
        assert value.type.tensor_type.elem_type == want, value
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
    if pid_dim:
        by_name = {v.name: dims(v) for v in list(graph.input) + list(graph.output)}
        assert by_name["target"] == ["N", 3], by_name["target"]
        assert by_name["pid_in"] == by_name["pid_out"] == ["N", pid_dim], (by_name["pid_in"], by_name["pid_out"])
        assert meta.get("eeac.residual") == "pid", meta.get("eeac.residual")
        assert meta.get("eeac.pid_state_dim") == str(pid_dim), meta.get("eeac.pid_state_dim")
        for key in ["eeac.residual_pid", "eeac.target_layout", "eeac.pid_state_layout"]:
            assert meta.get(key), f"metadata {key} missing: {sorted(meta)}"
        ops -= RESIDUAL_OPS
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


def episodes_of(rows):
    """Whether each row starts an episode (its time t_s goes back)."""
    t_s = [float(r["t_s"]) for r in rows]
    return [i == 0 or t_s[i] <= t_s[i - 1] for i in range(len(rows))]


def step_residual(session, obs, rows, outputs):
    """Runs a residual model one row at a time, its states zeroed where an
    episode starts and fed back otherwise; returns the values of `outputs`
    at every row, stacked."""
    target = np.array([[float(r[c]) for c in TARGET_COLUMNS] for r in rows], dtype=np.float64)
    names = [i.name for i in session.get_inputs()]
    widths = {i.name: i.shape[1] for i in session.get_inputs()}
    recurrent = "h_in" in names
    got = {name: [] for name in outputs}
    for i, fresh in enumerate(episodes_of(rows)):
        if fresh:
            pid = np.zeros((1, widths["pid_in"]), dtype=np.float64)
            h = np.zeros((1, widths["h_in"]), dtype=np.float32) if recurrent else None
        feed = {"obs": obs[i : i + 1], "target": target[i : i + 1], "pid_in": pid}
        wanted = list(outputs) + ["pid_out"] + (["h_out"] if recurrent else [])
        if recurrent:
            feed["h_in"] = h
        values = dict(zip(wanted, session.run(wanted, feed)))
        pid = values["pid_out"]
        if recurrent:
            h = values["h_out"]
        for name in outputs:
            got[name].append(values[name][0])
    return {name: np.array(v) for name, v in got.items()}


def read_trace(trace: str):
    with open(trace, newline="") as f:
        rows = list(csv.DictReader(f))
    obs_cols = sorted((c for c in rows[0] if c.startswith("obs")), key=lambda c: int(c[3:]))
    # float32 from the shortest decimal form eeac wrote: the exact inputs.
    obs = np.array([[float(r[c]) for c in obs_cols] for r in rows], dtype=np.float32)
    return rows, obs


def run(path: str, trace: str, tolerance: float) -> int:
    rows, obs = read_trace(trace)
    want = np.array([[float(r[f"action{k}"]) for k in range(1, 5)] for r in rows])
    want = np.clip(want, 0.0, 1.0)
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    # A run's critic-only inputs (the last trace columns) are not the model's.
    width = session.get_inputs()[0].shape[1]
    assert width <= obs.shape[1], (width, obs.shape)
    obs = obs[:, :width]
    state = [i for i in session.get_inputs() if i.name == "h_in"]
    if any(i.name == "pid_in" for i in session.get_inputs()):
        want = np.array([[float(r[f"applied{k}"]) for k in range(1, 5)] for r in rows])
        got = step_residual(session, obs, rows, ["duty"])["duty"].astype(np.float32)
    elif state:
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


def pid(path: str, trace: str, expected: str) -> int:
    rows, obs = read_trace(trace)
    model = onnx.load(path)
    # The PID's own duty, an inner value of the graph, made an output.
    model.graph.output.append(onnx.helper.make_tensor_value_info("pid.duty", onnx.TensorProto.FLOAT, ["N", 4]))
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    obs = obs[:, : session.get_inputs()[0].shape[1]]
    got = step_residual(session, obs, rows, ["pid.duty"])["pid.duty"].astype(np.float32)
    with open(expected) as f:
        want = np.array([[float(v) for v in line.split()] for line in f if line.strip()], dtype=np.float32)
    assert got.shape == want.shape, (got.shape, want.shape)
    differ = int(np.sum(np.any(got.view(np.uint32) != want.view(np.uint32), axis=1)))
    print(
        f"onnxruntime {ort.__version__}: the PID's duty over {len(got)} steps, {differ} steps not bit for bit "
        f"eeac's (max |onnx - eeac| = {float(np.max(np.abs(got.astype(np.float64) - want))):.3g})"
    )
    return 0 if differ == 0 else 1


def main() -> int:
    mode = sys.argv[1]
    if mode == "check":
        state_dim = int(sys.argv[4]) if len(sys.argv) > 4 else 0
        pid_dim = int(sys.argv[5]) if len(sys.argv) > 5 else 0
        return check(sys.argv[2], int(sys.argv[3]), state_dim, pid_dim)
    if mode == "pid":
        return pid(sys.argv[2], sys.argv[3], sys.argv[4])
    if mode == "run":
        tolerance = float(sys.argv[4]) if len(sys.argv) > 4 else 1e-5
        return run(sys.argv[2], sys.argv[3], tolerance)
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
