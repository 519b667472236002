//! A trained policy as an ONNX model.
//!
//! The graph takes `obs` (`float[N, obs_dim]`, the raw observation in the
//! layout of `eeac_common::observation`) and gives `duty` (`float[N, 4]`):
//!
//! ```text
//! obs ─ Sub(mean) ─ Mul(1/std) ─ Clip(±10) ─ Gemm ─ Tanh ─ Gemm ─ Tanh ─ Gemm ─ [Clip(±15) ─ Sigmoid] ─ Clip(0, 1) ─ duty
//! ```
//!
//! The normalisation nodes are left out when the run did not normalise
//! observations, and the sigmoid pair for the linear head. The normaliser's
//! `mean` and `1/std` are the `f32` values eeac's own controller multiplies
//! by, and the sigmoid's input clamp is the head's ±15, so the graph computes
//! eeac's arithmetic step for step; it differs only in the hidden `tanh`
//! (eeac's rational approximation against the runtime's) and in the
//! summation order a runtime picks for `Gemm`.
//!
//! # A recurrent policy
//!
//! A policy trained with `ppo.recurrent = "gru"` also takes `h_in`
//! (`float[N, H]`, the GRU's state entering the step) and also gives
//! `h_out` (`float[N, H]`, the state leaving it):
//!
//! ```text
//! obs ─ [Sub ─ Mul ─ Clip] ─ Unsqueeze ─┐
//! h_in ──────────────────── Unsqueeze ─ GRU ─ Squeeze ─ h_out ─ Gemm ─ Tanh ─ Gemm ─ [Clip ─ Sigmoid] ─ Clip(0, 1) ─ duty
//! ```
//!
//! The caller zeroes `h_in` at the first step of each episode and passes
//! each step's `h_out` back as the next step's `h_in`, as eeac's evaluator
//! carries the state; `h_out` is also the MLP's input, the GRU's output
//! with no activation after it.
//!
//! The cell is ONNX's `GRU` operator (the version opset 13 holds, GRU-7)
//! run over a sequence of one step (`Unsqueeze` and `Squeeze` add and
//! remove its sequence and direction axes) with `linear_before_reset = 1`:
//! the candidate state is `tanh(W_n x + b_in + r ⊙ (R_n h + b_hn))`, the
//! reset gate applied after the recurrent product, which is PyTorch's and
//! eeac's cell (`common/src/nn/gru.rs`) exactly; the default
//! `linear_before_reset = 0` would be another cell. The operator was
//! chosen over the same cell built from `Gemm`, `Add`, `Sigmoid`, `Tanh`
//! and `Mul` nodes because it is one node that says what it is: runtimes
//! (onnxruntime's CPU provider among them) and converters map it to their
//! own recurrent kernels, its attributes name the variant, onnx.checker
//! checks its shapes, and PyTorch's exporter writes `nn.GRU` the same way.
//! Its price is the gate order: ONNX stacks the blocks `z`, `r`, `h` where
//! the checkpoint stacks `r`, `z`, `n`, so the writer reorders the rows of
//! `W_ih` and `W_hh` and both biases (`W = [W_iz; W_ir; W_in]`,
//! `B = [b_iz, b_ir, b_in, b_hz, b_hr, b_hn]`). A runtime computes the
//! gates with its own sigmoid and tanh, so the state differs from eeac's by
//! rounding, as the hidden layers' `Tanh` does; the end-to-end test
//! measures the duty over a whole episode with the state fed back.
//!
//! # A residual policy
//!
//! A policy trained with `residual.enabled` adds its output to a PID's
//! duty, and the graph holds that PID: it also takes `target`
//! (`double[N, 3]`, the target rate in force, rad/s, which the observed
//! rate error is taken from) and `pid_in` (`double[N, 7]`, the PID's state
//! entering the step, in the layout of [`super::model::PID_STATE_DIM`]),
//! and also gives `pid_out` (`double[N, 7]`, the state leaving it):
//!
//! ```text
//! obs ─ Slice(0:3) ─ Cast(double) ─┐
//! target ──────────────────────────┼─ PID ─ mixer ─ Clip(0, 1) ─ Cast(float) ─┐
//! pid_in ──────────────────────────┘   └─ anti-windup ─ Concat ─ pid_out       │
//! obs ─ … network … ─ [Clip ─ Sigmoid] ─────────────────────────────────────── Add ─ Clip(0, 1) ─ duty
//! ```
//!
//! The network's output is the head's, not clipped (a correction may be
//! negative), and is added in `float` to the PID's duty rounded to `float`,
//! as the simulator adds them. The PID is `common/src/pid.rs`'s step in
//! `double` node for node, in the same order of operations: the rate error
//! and the measured rate `target − error` in deg/s (`Mul` by 180/π as
//! `f64::to_degrees`), the derivative of the measured rate (chosen by
//! `Where` when the state says there is a previous step), the integral
//! clamped per axis (`Max` and `Min`: `Clip` takes scalar bounds only),
//! the command limit (`Abs`, `Greater` and a `ReduceMax` over the axes say
//! whether it cut), the mixer, and the conditional integration (`Where`).
//! The mixer's
//! branches are all computed and one is chosen by `Where`: the commands
//! mixed whole, roll and pitch scaled down together with yaw dropped, and
//! yaw scaled down by bisection, which is unrolled into its 40 rounds
//! (each a `Where` on the spread of the motors, `ReduceMax` − `ReduceMin`);
//! then the throttle shift. Each elementwise `double` operation is
//! correctly rounded, as Rust's are, so the PID's duty and state are
//! eeac's bit for bit; the end-to-end test checks the duty on every step of
//! an episode.
//!
//! # Format
//!
//! Only opset 13 operators of the default domain are used (`Sub`, `Mul`,
//! `Clip`, `Gemm`, `Tanh`, `Sigmoid`; for a recurrent policy `GRU`,
//! `Unsqueeze`, `Squeeze`; for a residual policy's PID `Slice`, `Cast`,
//! `Add`, `Div`, `Neg`, `Abs`, `Max`, `Min`, `ReduceMax`, `ReduceMin`,
//! `Equal`, `Greater`, `GreaterOrEqual`, `Less`, `LessOrEqual`, `Not`,
//! `And`, `Or`, `Where`, `Shape`, `Expand` and `Concat`), in IR version 7,
//! which every ONNX runtime since 2020 reads. The model's `metadata_props`
//! carry the source checkpoint's step, policy version, run id and tensor
//! digest, the head, and the observation layout (and a residual policy's
//! PID and the layouts of its target and state).
//!
//! The protobuf messages below are the subset of `onnx.proto` (ONNX 1.8+,
//! `onnx/onnx.proto` in the ONNX repository) that such a model needs, with
//! that file's field numbers; prost encodes them. Fields left at their
//! defaults are not written, which is what `onnx.proto`'s optional fields
//! mean by absent.

use prost::Message;

use super::model::{GruLayer, PID_STATE_DIM, PolicyModel, ResidualPid, gate_block};

/// `onnx.proto`'s `ModelProto`.
#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    /// The IR version the model follows.
    #[prost(int64, tag = "1")]
    ir_version: i64,
    /// Operator sets the graph uses.
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
    /// The tool that wrote the model.
    #[prost(string, tag = "2")]
    producer_name: String,
    /// Its version.
    #[prost(string, tag = "3")]
    producer_version: String,
    /// Reverse-DNS namespace of the model.
    #[prost(string, tag = "4")]
    domain: String,
    /// The model's own version.
    #[prost(int64, tag = "5")]
    model_version: i64,
    /// Human-readable description.
    #[prost(string, tag = "6")]
    doc_string: String,
    /// The computation.
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    /// Free-form key–value metadata.
    #[prost(message, repeated, tag = "14")]
    metadata_props: Vec<StringStringEntryProto>,
}

/// `onnx.proto`'s `OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
struct OperatorSetIdProto {
    /// Operator domain; empty is the default `ai.onnx` domain.
    #[prost(string, tag = "1")]
    domain: String,
    /// Opset version.
    #[prost(int64, tag = "2")]
    version: i64,
}

/// `onnx.proto`'s `StringStringEntryProto`.
#[derive(Clone, PartialEq, Message)]
struct StringStringEntryProto {
    /// Key.
    #[prost(string, tag = "1")]
    key: String,
    /// Value.
    #[prost(string, tag = "2")]
    value: String,
}

/// `onnx.proto`'s `GraphProto`.
#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    /// Nodes in topological order.
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    /// Graph name.
    #[prost(string, tag = "2")]
    name: String,
    /// Constant tensors (weights).
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    /// Human-readable description.
    #[prost(string, tag = "10")]
    doc_string: String,
    /// Graph inputs.
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    /// Graph outputs.
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

/// `onnx.proto`'s `NodeProto`.
#[derive(Clone, PartialEq, Message)]
struct NodeProto {
    /// Input value names.
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    /// Output value names.
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    /// Node name.
    #[prost(string, tag = "3")]
    name: String,
    /// Operator.
    #[prost(string, tag = "4")]
    op_type: String,
    /// Operator attributes.
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

/// `onnx.proto`'s `AttributeProto`, integer and integer-list attributes
/// only.
#[derive(Clone, PartialEq, Message)]
struct AttributeProto {
    /// Attribute name.
    #[prost(string, tag = "1")]
    name: String,
    /// Integer value.
    #[prost(int64, tag = "3")]
    i: i64,
    /// Integer-list value.
    #[prost(int64, repeated, tag = "8")]
    ints: Vec<i64>,
    /// Which value field is set (`AttributeType`).
    #[prost(int32, tag = "20")]
    r#type: i32,
}

/// `AttributeProto.AttributeType.INT`.
const ATTRIBUTE_INT: i32 = 2;

/// `AttributeProto.AttributeType.INTS`.
const ATTRIBUTE_INTS: i32 = 7;

/// `onnx.proto`'s `TensorProto`, with the data as raw little-endian bytes.
#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    /// Dimensions, outermost first.
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    /// Element type (`TensorProto.DataType`).
    #[prost(int32, tag = "2")]
    data_type: i32,
    /// Tensor name.
    #[prost(string, tag = "8")]
    name: String,
    /// Elements, row-major, little-endian.
    #[prost(bytes = "vec", tag = "9")]
    raw_data: Vec<u8>,
}

/// `TensorProto.DataType.FLOAT`.
const FLOAT: i32 = 1;

/// `TensorProto.DataType.INT64`.
const INT64: i32 = 7;

/// `TensorProto.DataType.DOUBLE`.
const DOUBLE: i32 = 11;

/// `onnx.proto`'s `ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
struct ValueInfoProto {
    /// Value name.
    #[prost(string, tag = "1")]
    name: String,
    /// Its type.
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
    /// Human-readable description.
    #[prost(string, tag = "3")]
    doc_string: String,
}

/// `onnx.proto`'s `TypeProto`, tensor types only (the `tensor_type` arm of
/// its `value` oneof).
#[derive(Clone, PartialEq, Message)]
struct TypeProto {
    /// A tensor type.
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TensorTypeProto>,
}

/// `onnx.proto`'s `TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
struct TensorTypeProto {
    /// Element type (`TensorProto.DataType`).
    #[prost(int32, tag = "1")]
    elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

/// `onnx.proto`'s `TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
struct TensorShapeProto {
    /// Dimensions, outermost first.
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

/// `onnx.proto`'s `TensorShapeProto.Dimension`: a size or a symbolic name
/// (its `value` oneof; exactly one is set).
#[derive(Clone, PartialEq, Message)]
struct Dimension {
    /// A fixed size.
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    /// A named, free size.
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

/// IR version written (ONNX 1.8's, the first with opset 13).
pub const IR_VERSION: i64 = 7;

/// Opset of the default domain the graph uses.
pub const OPSET: i64 = 13;

/// Name of the graph input.
pub const INPUT: &str = "obs";

/// Name of the graph output.
pub const OUTPUT: &str = "duty";

/// Name of a recurrent model's second input, the state entering the step.
pub const STATE_INPUT: &str = "h_in";

/// Name of a recurrent model's second output, the state leaving the step.
pub const STATE_OUTPUT: &str = "h_out";

/// Name of a residual model's input of the target rate in force.
pub const TARGET_INPUT: &str = "target";

/// Name of a residual model's input of the PID's state entering the step.
pub const PID_INPUT: &str = "pid_in";

/// Name of a residual model's output of the PID's state leaving the step.
pub const PID_OUTPUT: &str = "pid_out";

/// A `float` tensor initializer.
fn tensor(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        name: name.to_owned(),
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

/// A `float[N, width]` value with a free batch dimension `N`.
fn batch_value(name: &str, width: usize, doc: &str) -> ValueInfoProto {
    typed_batch_value(name, FLOAT, width, doc)
}

/// A `[N, width]` value of element type `elem_type` with a free batch
/// dimension `N`.
fn typed_batch_value(name: &str, elem_type: i32, width: usize, doc: &str) -> ValueInfoProto {
    let dims = vec![
        Dimension { dim_value: None, dim_param: Some("N".into()) },
        Dimension { dim_value: Some(width as i64), dim_param: None },
    ];
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type, shape: Some(TensorShapeProto { dim: dims }) }),
        }),
        doc_string: doc.to_owned(),
    }
}

/// Builds the graph node by node, naming each value after its node.
struct Builder {
    /// Nodes so far.
    nodes: Vec<NodeProto>,
    /// Initializers so far.
    initializers: Vec<TensorProto>,
}

impl Builder {
    /// Adds node `name` applying `op` to `inputs`, with integer
    /// `attributes`; its output is named `name` too.
    fn node(&mut self, name: &str, op: &str, inputs: &[&str], attributes: &[(&str, i64)]) -> String {
        self.node_with_outputs(name, op, inputs, &[name], attributes);
        name.to_owned()
    }

    /// Adds node `name` applying `op` to `inputs`, with integer
    /// `attributes`, writing `outputs` (an empty name leaves an optional
    /// output out).
    fn node_with_outputs(
        &mut self,
        name: &str,
        op: &str,
        inputs: &[&str],
        outputs: &[&str],
        attributes: &[(&str, i64)],
    ) {
        let attribute = attributes
            .iter()
            .map(|&(n, i)| AttributeProto { name: n.to_owned(), i, ints: Vec::new(), r#type: ATTRIBUTE_INT })
            .collect();
        self.push(name, op, inputs, outputs, attribute);
    }

    /// Adds node `name` applying `op` to `inputs`, writing `outputs`, with
    /// `attribute`.
    fn push(&mut self, name: &str, op: &str, inputs: &[&str], outputs: &[&str], attribute: Vec<AttributeProto>) {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: outputs.iter().map(|s| (*s).to_owned()).collect(),
            name: name.to_owned(),
            op_type: op.to_owned(),
            attribute,
        });
    }

    /// Adds a `double` constant and returns its name.
    fn constant_f64(&mut self, name: &str, dims: &[usize], data: &[f64]) -> String {
        self.constant_raw(name, dims, DOUBLE, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// Adds a constant of `data_type` whose little-endian bytes are
    /// `raw_data` and returns its name.
    fn constant_raw(&mut self, name: &str, dims: &[usize], data_type: i32, raw_data: Vec<u8>) -> String {
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type,
            name: name.to_owned(),
            raw_data,
        });
        name.to_owned()
    }

    /// `x[:, start..end]`, with its bounds as constants named after the
    /// node.
    fn columns(&mut self, name: &str, x: &str, start: i64, end: i64) -> String {
        let starts = self.constant_i64(&format!("{name}.starts"), &[1], &[start]);
        let ends = self.constant_i64(&format!("{name}.ends"), &[1], &[end]);
        let axes = self.constant_i64(&format!("{name}.axes"), &[1], &[1]);
        self.node(name, "Slice", &[x, &starts, &ends, &axes], &[])
    }

    /// `op` (`ReduceMax`, `ReduceMin`) of `x` over its second axis, kept as
    /// an axis of one: `[N, k]` to `[N, 1]`.
    fn reduce_columns(&mut self, name: &str, op: &str, x: &str) -> String {
        let attribute = vec![
            AttributeProto { name: "axes".into(), i: 0, ints: vec![1], r#type: ATTRIBUTE_INTS },
            AttributeProto { name: "keepdims".into(), i: 1, ints: Vec::new(), r#type: ATTRIBUTE_INT },
        ];
        self.push(name, op, &[x], &[name], attribute);
        name.to_owned()
    }

    /// The largest minus the smallest of each row of `x` (`[N, 4]`, the
    /// motors), `[N, 1]`, as `pid::mix` takes the spread.
    fn spread(&mut self, name: &str, x: &str) -> String {
        let hi = self.reduce_columns(&format!("{name}.max"), "ReduceMax", x);
        let lo = self.reduce_columns(&format!("{name}.min"), "ReduceMin", x);
        self.node(name, "Sub", &[&hi, &lo], &[])
    }

    /// Adds a constant and returns its name.
    fn constant(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        self.initializers.push(tensor(name, dims, data));
        name.to_owned()
    }

    /// Adds an `int64` constant and returns its name.
    fn constant_i64(&mut self, name: &str, dims: &[usize], data: &[i64]) -> String {
        self.constant_raw(name, dims, INT64, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// `Clip(x, lo, hi)` with scalar bounds named after the node.
    fn clip(&mut self, name: &str, x: &str, lo: f32, hi: f32) -> String {
        let lo = self.constant(&format!("{name}.min"), &[], &[lo]);
        let hi = self.constant(&format!("{name}.max"), &[], &[hi]);
        self.node(name, "Clip", &[x, &lo, &hi], &[])
    }
}

/// The checkpoint's gate blocks `r`, `z`, `n` of `block` values each,
/// restacked in ONNX's order `z`, `r`, `h`.
fn onnx_gate_order(values: &[f32], block: usize) -> Vec<f32> {
    [1, 0, 2].into_iter().flat_map(|g| gate_block(values, g, block).iter().copied()).collect()
}

/// Adds one step of the GRU `g` on `x` (`[N, in]`) from the graph input
/// [`STATE_INPUT`]; returns the state it leaves, the graph output
/// [`STATE_OUTPUT`].
fn gru_step(b: &mut Builder, g: &GruLayer, x: &str) -> String {
    let h = g.hidden;
    let w = b.constant("policy.gru.W", &[1, 3 * h, g.n_in], &onnx_gate_order(&g.w_ih, h * g.n_in));
    let r = b.constant("policy.gru.R", &[1, 3 * h, h], &onnx_gate_order(&g.w_hh, h * h));
    let bias: Vec<f32> = onnx_gate_order(&g.b_ih, h).into_iter().chain(onnx_gate_order(&g.b_hh, h)).collect();
    let bias = b.constant("policy.gru.B", &[1, 6 * h], &bias);
    // The operator takes a sequence [steps, N, in] and states
    // [directions, N, H]: here one step, one direction.
    let axes = b.constant_i64("policy.gru.axes", &[1], &[0]);
    let seq = b.node("policy.gru.x", "Unsqueeze", &[x, &axes], &[]);
    let h0 = b.node("policy.gru.h0", "Unsqueeze", &[STATE_INPUT, &axes], &[]);
    // No sequence lengths (every sequence is the one step); of the outputs
    // only the last state Y_h, [1, N, H]: Y would repeat it with one more
    // axis.
    b.node_with_outputs(
        "policy.gru",
        "GRU",
        &[&seq, &w, &r, &bias, "", &h0],
        &["", "policy.gru.h"],
        &[("hidden_size", h as i64), ("linear_before_reset", 1)],
    );
    b.node_with_outputs("policy.gru.squeeze", "Squeeze", &["policy.gru.h", &axes], &[STATE_OUTPUT], &[]);
    STATE_OUTPUT.to_owned()
}

/// Adds the residual PID's step on its rate error (`obs[:, 0:3]`), the graph
/// inputs [`TARGET_INPUT`] and [`PID_INPUT`]: writes the graph output
/// [`PID_OUTPUT`] and returns the name of its duty, `float[N, 4]`. Node for
/// node `PidController::update` of `common/src/pid.rs` in `double`, every
/// operation in its order; where it branches, both sides are computed and
/// `Where` chooses.
fn residual_pid(b: &mut Builder, pid: &ResidualPid, dt_s: f64) -> String {
    let g = &pid.gains;
    let zero = b.constant_f64("pid.zero", &[], &[0.0]);
    let one = b.constant_f64("pid.one", &[], &[1.0]);
    let half = b.constant_f64("pid.half", &[], &[0.5]);
    let deg = b.constant_f64("pid.deg_per_rad", &[], &[ResidualPid::DEG_PER_RAD]);
    let dt = b.constant_f64("pid.dt_s", &[], &[dt_s]);

    // The error and the measured rate target − error, in deg/s.
    let error = b.columns("pid.error_f32", INPUT, 0, 3);
    b.push("pid.error_rad_s", "Cast", &[&error], &["pid.error_rad_s"], vec![int_attribute("to", DOUBLE.into())]);
    let e = b.node("pid.error_deg_s", "Mul", &["pid.error_rad_s", &deg], &[]);
    let measured = b.node("pid.measured_rad_s", "Sub", &[TARGET_INPUT, "pid.error_rad_s"], &[]);
    let measured = b.node("pid.measured_deg_s", "Mul", &[&measured, &deg], &[]);

    // The state: the integral, the previous measured rate, and whether
    // there is one (no derivative at an episode's first step).
    let integral_in = b.columns("pid.integral_in", PID_INPUT, 0, 3);
    let measured_in = b.columns("pid.measured_in", PID_INPUT, 3, 6);
    let started = b.columns("pid.started_in", PID_INPUT, 6, PID_STATE_DIM as i64);
    let fresh = b.node("pid.fresh", "Equal", &[&started, &zero], &[]);
    let has_previous = b.node("pid.has_previous", "Not", &[&fresh], &[]);
    let change = b.node("pid.measured_change", "Sub", &[&measured, &measured_in], &[]);
    let slope = b.node("pid.measured_slope", "Div", &[&change, &dt], &[]);
    let rate_of_change = b.node("pid.rate_of_change", "Where", &[&has_previous, &slope, &zero], &[]);

    // The integral, clamped per axis to its bound.
    let step = b.node("pid.error_dt", "Mul", &[&e, &dt], &[]);
    let candidate = b.node("pid.integral_sum", "Add", &[&integral_in, &step], &[]);
    let bound = pid.integral_bound_deg();
    let low = b.constant_f64("pid.integral_bound_low", &[3], &bound.map(|v| -v));
    let high = b.constant_f64("pid.integral_bound_high", &[3], &bound);
    let candidate = b.node("pid.integral_above_low", "Max", &[&candidate, &low], &[]);
    let candidate = b.node("pid.integral", "Min", &[&candidate, &high], &[]);

    // The command (P·e + I·∫e − D·dΩ/dt) · output_scale.
    let kp = b.constant_f64("pid.kp", &[3], &pid.gain(0));
    let ki = b.constant_f64("pid.ki", &[3], &pid.gain(1));
    let kd = b.constant_f64("pid.kd", &[3], &pid.gain(2));
    let scale = b.constant_f64("pid.output_scale", &[], &[g.output_scale]);
    let p = b.node("pid.p", "Mul", &[&e, &kp], &[]);
    let i = b.node("pid.i", "Mul", &[&candidate, &ki], &[]);
    let pi = b.node("pid.pi", "Add", &[&p, &i], &[]);
    let d = b.node("pid.d", "Mul", &[&rate_of_change, &kd], &[]);
    let sum = b.node("pid.sum", "Sub", &[&pi, &d], &[]);
    let mut axis = b.node("pid.command", "Mul", &[&sum, &scale], &[]);

    // The command limit, and whether it cut an axis.
    let mut limited = None;
    if let Some(limit) = g.command_limit {
        let low = b.constant_f64("pid.command_limit_low", &[3], &limit.map(|v| -v));
        let high = b.constant_f64("pid.command_limit_high", &[3], &limit);
        let size = b.node("pid.command_size", "Abs", &[&axis], &[]);
        let cut = b.node("pid.command_cut", "Greater", &[&size, &high], &[]);
        b.push(
            "pid.command_cut_count",
            "Cast",
            &[&cut],
            &["pid.command_cut_count"],
            vec![int_attribute("to", DOUBLE.into())],
        );
        let any = b.reduce_columns("pid.command_cut_any", "ReduceMax", "pid.command_cut_count");
        limited = Some(b.node("pid.limited", "Greater", &[&any, &zero], &[]));
        let above = b.node("pid.command_above_low", "Max", &[&axis, &low], &[]);
        axis = b.node("pid.command_limited", "Min", &[&above, &high], &[]);
    }

    // The mixer (`pid::mix`): roll and pitch, then yaw.
    let column = |c: usize| -> [f64; 4] { std::array::from_fn(|m| eeac_common::pid::MIXER[m][c]) };
    let mix_roll = b.constant_f64("pid.mixer.roll", &[4], &column(0));
    let mix_pitch = b.constant_f64("pid.mixer.pitch", &[4], &column(1));
    let mix_yaw = b.constant_f64("pid.mixer.yaw", &[4], &column(2));
    let roll = b.columns("pid.roll", &axis, 0, 1);
    let pitch = b.columns("pid.pitch", &axis, 1, 2);
    let yaw = b.columns("pid.yaw", &axis, 2, 3);
    let roll = b.node("pid.mix.roll", "Mul", &[&roll, &mix_roll], &[]);
    let pitch = b.node("pid.mix.pitch", "Mul", &[&pitch, &mix_pitch], &[]);
    let roll_pitch = b.node("pid.mix.roll_pitch", "Add", &[&roll, &pitch], &[]);
    let yaw_part = b.node("pid.mix.yaw", "Mul", &[&yaw, &mix_yaw], &[]);
    let whole = b.node("pid.mix.whole", "Add", &[&roll_pitch, &yaw_part], &[]);
    let whole_spread = b.spread("pid.mix.whole_spread", &whole);
    let too_wide = b.node("pid.mix.too_wide", "Greater", &[&whole_spread, &one], &[]);
    // Roll and pitch alone span the duty range: scaled down together,
    // yaw dropped.
    let rp_spread = b.spread("pid.mix.roll_pitch_spread", &roll_pitch);
    let rp_too_wide = b.node("pid.mix.roll_pitch_too_wide", "GreaterOrEqual", &[&rp_spread, &one], &[]);
    let rp_scale = b.node("pid.mix.roll_pitch_scale", "Div", &[&one, &rp_spread], &[]);
    let scaled = b.node("pid.mix.scaled", "Mul", &[&rp_scale, &roll_pitch], &[]);
    // Otherwise yaw scaled by the largest k in [0, 1] whose spread fits,
    // found by 40 rounds of bisection: k = 0.5 · (ok + too_much).
    let with_yaw = |b: &mut Builder, name: &str, k: &str| -> String {
        let k_yaw = b.node(&format!("{name}.k_mixer"), "Mul", &[k, &mix_yaw], &[]);
        let part = b.node(&format!("{name}.yaw"), "Mul", &[&k_yaw, &yaw], &[]);
        b.node(name, "Add", &[&roll_pitch, &part], &[])
    };
    let (mut ok, mut too_much) = (zero.clone(), one.clone());
    for r in 0..40 {
        let name = format!("pid.mix.bisect{r}");
        let sum = b.node(&format!("{name}.sum"), "Add", &[&ok, &too_much], &[]);
        let k = b.node(&format!("{name}.k"), "Mul", &[&half, &sum], &[]);
        let trial = with_yaw(b, &format!("{name}.trial"), &k);
        let spread = b.spread(&format!("{name}.spread"), &trial);
        let fits = b.node(&format!("{name}.fits"), "LessOrEqual", &[&spread, &one], &[]);
        let next_ok = b.node(&format!("{name}.ok"), "Where", &[&fits, &k, &ok], &[]);
        too_much = b.node(&format!("{name}.too_much"), "Where", &[&fits, &too_much, &k], &[]);
        ok = next_ok;
    }
    let bisected = with_yaw(b, "pid.mix.bisected", &ok);
    let cut = b.node("pid.mix.cut", "Where", &[&rp_too_wide, &scaled, &bisected], &[]);
    let delta = b.node("pid.mix.delta", "Where", &[&too_wide, &cut, &whole], &[]);
    // The whole set shifted into [0, 1], moving the throttle as little as
    // possible.
    let throttle = b.constant_f64("pid.throttle", &[], &[g.throttle]);
    let lo = b.reduce_columns("pid.mix.lowest", "ReduceMin", &delta);
    let hi = b.reduce_columns("pid.mix.highest", "ReduceMax", &delta);
    let lowest = b.node("pid.mix.lowest_duty", "Add", &[&throttle, &lo], &[]);
    let highest = b.node("pid.mix.highest_duty", "Add", &[&throttle, &hi], &[]);
    let below = b.node("pid.mix.below", "Less", &[&lowest, &zero], &[]);
    let above = b.node("pid.mix.above", "Greater", &[&highest, &one], &[]);
    let up = b.node("pid.mix.shift_up", "Neg", &[&lowest], &[]);
    let down = b.node("pid.mix.shift_down", "Sub", &[&one, &highest], &[]);
    let down = b.node("pid.mix.shift_down_or_none", "Where", &[&above, &down, &zero], &[]);
    let shift = b.node("pid.mix.shift", "Where", &[&below, &up, &down], &[]);
    let unshifted = b.node("pid.mix.unshifted", "Equal", &[&shift, &zero], &[]);
    let shifted = b.node("pid.mix.shifted", "Not", &[&unshifted], &[]);
    let base = b.node("pid.mix.base", "Add", &[&throttle, &shift], &[]);
    let duty = b.node("pid.mix.duty", "Add", &[&base, &delta], &[]);
    let duty = b.node("pid.mix.clip", "Clip", &[&duty, &zero, &one], &[]);
    b.push("pid.duty", "Cast", &[&duty], &["pid.duty"], vec![int_attribute("to", FLOAT.into())]);

    // Conditional integration: on a saturated step (the mixer saturated or
    // a command was cut) an integrator keeps its value where the new one
    // is larger in magnitude.
    let mut saturated = b.node("pid.mixer_saturated", "Or", &[&too_wide, &shifted], &[]);
    if let Some(limited) = limited {
        saturated = b.node("pid.saturated", "Or", &[&saturated, &limited], &[]);
    }
    let new_size = b.node("pid.integral_size", "Abs", &[&candidate], &[]);
    let old_size = b.node("pid.integral_in_size", "Abs", &[&integral_in], &[]);
    let grew = b.node("pid.integral_grew", "Greater", &[&new_size, &old_size], &[]);
    let hold = b.node("pid.integral_hold", "And", &[&saturated, &grew], &[]);
    let integral = b.node("pid.integral_out", "Where", &[&hold, &integral_in, &candidate], &[]);
    // The next state: the integral, this step's measured rate, and 1.
    let shape = b.node("pid.started_shape", "Shape", &[&started], &[]);
    let ones = b.node("pid.started_out", "Expand", &[&one, &shape], &[]);
    b.push("pid.state_out", "Concat", &[&integral, &measured, &ones], &[PID_OUTPUT], vec![int_attribute("axis", 1)]);
    "pid.duty".to_owned()
}

/// An integer attribute.
fn int_attribute(name: &str, i: i64) -> AttributeProto {
    AttributeProto { name: name.to_owned(), i, ints: Vec::new(), r#type: ATTRIBUTE_INT }
}

/// The ONNX model of `model`, serialised.
pub fn encode(model: &PolicyModel) -> Vec<u8> {
    let mut b = Builder { nodes: Vec::new(), initializers: Vec::new() };
    let dim = model.obs_dim();
    let mut x = INPUT.to_owned();
    if let Some(norm) = &model.norm {
        let mean = b.constant("obs_norm.mean", &[dim], &norm.mean);
        let inv_std = b.constant("obs_norm.inv_std", &[dim], &norm.inv_std);
        x = b.node("obs_norm.centred", "Sub", &[&x, &mean], &[]);
        x = b.node("obs_norm.scaled", "Mul", &[&x, &inv_std], &[]);
        x = b.clip("obs_norm.clipped", &x, -norm.clip, norm.clip);
    }
    if let Some(g) = &model.gru {
        x = gru_step(&mut b, g, &x);
    }
    let last = model.layers.len() - 1;
    for (l, layer) in model.layers.iter().enumerate() {
        let w = b.constant(&format!("policy.fc{l}.weight"), &[layer.n_out, layer.n_in], &layer.weight);
        let bias = b.constant(&format!("policy.fc{l}.bias"), &[layer.n_out], &layer.bias);
        // Gemm(A, B, C) with transB = 1 is A·Bᵀ + C: the weights stay in
        // their [out][in] layout.
        x = b.node(&format!("policy.fc{l}"), "Gemm", &[&x, &w, &bias], &[("transB", 1)]);
        if l < last {
            x = b.node(&format!("policy.tanh{l}"), "Tanh", &[&x], &[]);
        }
    }
    if let Some(limit) = model.sigmoid_limit() {
        x = b.clip("head.clamped", &x, -limit, limit);
        x = b.node("head.sigmoid", "Sigmoid", &[&x], &[]);
    }
    if let Some(pid) = &model.residual {
        // The network's output is a correction to the PID's duty, added in
        // float as the simulator adds them, then clipped.
        let pid_duty = residual_pid(&mut b, pid, model.dt_s);
        x = b.node("residual.duty", "Add", &[&pid_duty, &x], &[]);
    }
    let out = b.clip("duty.clip", &x, 0.0, 1.0);
    // The last node writes the graph output under its public name.
    b.nodes.last_mut().expect("the graph has nodes").output = vec![OUTPUT.to_owned()];
    debug_assert_eq!(out, "duty.clip");

    let mut input = vec![batch_value(INPUT, dim, &model.obs_layout())];
    let mut output = vec![batch_value(
        OUTPUT,
        4,
        "PWM duty per motor (1 front-left, 2 front-right, 3 rear-right, 4 rear-left), in [0, 1]",
    )];
    if let Some(layout) = model.state_layout() {
        input.push(batch_value(STATE_INPUT, model.state_dim(), &layout));
        output.push(batch_value(STATE_OUTPUT, model.state_dim(), &layout));
    }
    if let (Some(target), Some(layout)) = (model.target_layout(), model.pid_state_layout()) {
        input.push(typed_batch_value(TARGET_INPUT, DOUBLE, 3, &target));
        input.push(typed_batch_value(PID_INPUT, DOUBLE, model.pid_state_dim(), &layout));
        output.push(typed_batch_value(PID_OUTPUT, DOUBLE, model.pid_state_dim(), &layout));
    }
    let graph = GraphProto {
        node: b.nodes,
        name: "eeac_policy".into(),
        initializer: b.initializers,
        doc_string: model.describe(),
        input,
        output,
    };
    let metadata_props = model
        .metadata()
        .into_iter()
        .map(|(key, value)| StringStringEntryProto { key: key.to_owned(), value })
        .collect();
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "eeac".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: "eeac".into(),
        model_version: 1,
        doc_string: model.describe(),
        graph: Some(graph),
        metadata_props,
    }
    .encode_to_vec()
}

#[cfg(test)]
mod tests {
    use sha2::{Digest, Sha256};

    use super::super::model::tests::{best_pid, gru_model, model, residual_model};
    use super::*;

    fn floats(t: &TensorProto) -> Vec<f32> {
        t.raw_data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect()
    }

    fn initializer<'g>(g: &'g GraphProto, name: &str) -> &'g TensorProto {
        g.initializer.iter().find(|t| t.name == name).unwrap_or_else(|| panic!("no initializer {name}"))
    }

    #[test]
    fn a_recurrent_model_takes_and_gives_the_state_through_one_gru_node() {
        let m = gru_model(8, true);
        let back = ModelProto::decode(encode(&m).as_slice()).expect("decodes");
        let g = back.graph.expect("graph");
        let names = |v: &[ValueInfoProto]| v.iter().map(|v| v.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&g.input), [INPUT, STATE_INPUT]);
        assert_eq!(names(&g.output), [OUTPUT, STATE_OUTPUT]);
        let width = |v: &ValueInfoProto| {
            v.r#type.as_ref().and_then(|t| t.tensor_type.as_ref()).and_then(|t| t.shape.as_ref()).expect("shape").dim[1]
                .dim_value
        };
        assert_eq!((width(&g.input[1]), width(&g.output[1])), (Some(8), Some(8)));
        assert!(g.input[1].doc_string.contains("0 at the first step of an episode"), "{}", g.input[1].doc_string);
        let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(
            ops,
            [
                "Sub",
                "Mul",
                "Clip",
                "Unsqueeze",
                "Unsqueeze",
                "GRU",
                "Squeeze",
                "Gemm",
                "Tanh",
                "Gemm",
                "Clip",
                "Sigmoid",
                "Clip"
            ]
        );
        let gru = g.node.iter().find(|n| n.op_type == "GRU").expect("GRU node");
        let attrs: Vec<(&str, i64)> = gru.attribute.iter().map(|a| (a.name.as_str(), a.i)).collect();
        assert_eq!(attrs, [("hidden_size", 8), ("linear_before_reset", 1)]);
        assert_eq!(gru.input[4], "", "no sequence lengths");
        assert_eq!(gru.output, ["", "policy.gru.h"]);
        // The squeezed last state is both the graph output and the MLP's input.
        let fc0 = g.node.iter().find(|n| n.name == "policy.fc0").expect("fc0");
        assert_eq!(fc0.input[0], STATE_OUTPUT);
        // Gate blocks reordered from the checkpoint's r, z, n to ONNX's z, r, h.
        let gl = m.gru.as_ref().expect("recurrent");
        let (w, r, bias) =
            (initializer(&g, "policy.gru.W"), initializer(&g, "policy.gru.R"), initializer(&g, "policy.gru.B"));
        assert_eq!(
            (w.dims.as_slice(), r.dims.as_slice(), bias.dims.as_slice()),
            (&[1, 24, 7][..], &[1, 24, 8][..], &[1, 48][..])
        );
        let (w, r, bias) = (floats(w), floats(r), floats(bias));
        for (onnx_gate, ours) in [(0, 1), (1, 0), (2, 2)] {
            assert_eq!(gate_block(&w, onnx_gate, 8 * 7), gate_block(&gl.w_ih, ours, 8 * 7));
            assert_eq!(gate_block(&r, onnx_gate, 8 * 8), gate_block(&gl.w_hh, ours, 8 * 8));
            assert_eq!(gate_block(&bias, onnx_gate, 8), gate_block(&gl.b_ih, ours, 8));
            assert_eq!(gate_block(&bias, 3 + onnx_gate, 8), gate_block(&gl.b_hh, ours, 8));
        }
        let axes = initializer(&g, "policy.gru.axes");
        assert_eq!((axes.data_type, axes.raw_data.as_slice()), (INT64, &0i64.to_le_bytes()[..]));
        let meta: Vec<(&str, &str)> = back.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
        assert!(meta.contains(&("eeac.state_dim", "8")) && meta.contains(&("eeac.recurrent", "gru")), "{meta:?}");
    }

    #[test]
    fn feed_forward_models_keep_their_bytes() {
        // SHA-256 of the encoding with the producer version left out (it
        // changes with every release): a change to the writer that alters
        // a feed-forward model shows here.
        for ((norm, sigmoid), want) in [
            ((true, true), "259f8b1f9694d63b09ea9137030ad9d47be867d422cfc6597ed292146d60f320"),
            ((false, false), "3f8bf24e4f6b489233f969040c6d78b14794acc786a3b413b14b145f4a9a2db3"),
        ] {
            let mut back = ModelProto::decode(encode(&model(norm, sigmoid)).as_slice()).expect("decodes");
            back.producer_version.clear();
            let digest: String = Sha256::digest(back.encode_to_vec()).iter().map(|b| format!("{b:02x}")).collect();
            assert_eq!(digest, want, "norm {norm}, sigmoid {sigmoid}");
        }
    }

    #[test]
    fn the_model_decodes_back_with_its_names_metadata_and_weights() {
        for (norm, sigmoid) in [(true, true), (false, false)] {
            let m = model(norm, sigmoid);
            let bytes = encode(&m);
            let back = ModelProto::decode(bytes.as_slice()).expect("decodes");
            assert_eq!((back.ir_version, back.opset_import[0].version), (IR_VERSION, OPSET));
            let g = back.graph.expect("graph");
            assert_eq!((g.input[0].name.as_str(), g.output[0].name.as_str()), (INPUT, OUTPUT));
            assert_eq!(g.nodes_output_last(), OUTPUT);
            let ops: Vec<&str> = g.node.iter().map(|n| n.op_type.as_str()).collect();
            let mut want = if norm { vec!["Sub", "Mul", "Clip"] } else { vec![] };
            want.extend(["Gemm", "Tanh", "Gemm", "Tanh", "Gemm"]);
            if sigmoid {
                want.extend(["Clip", "Sigmoid"]);
            }
            want.push("Clip");
            assert_eq!(ops, want);
            let w0 = g.initializer.iter().find(|t| t.name == "policy.fc0.weight").expect("fc0");
            assert_eq!(w0.dims, [32, m.obs_dim() as i64]);
            let floats: Vec<f32> =
                w0.raw_data.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
            assert_eq!(floats, m.layers[0].weight);
            let meta: Vec<(&str, &str)> =
                back.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
            assert!(meta.contains(&("eeac.step", "1234")), "{meta:?}");
            assert!(meta.iter().any(|(k, v)| *k == "eeac.tensors_sha256" && v.len() == 64), "{meta:?}");
        }
    }

    fn doubles(t: &TensorProto) -> Vec<f64> {
        assert_eq!(t.data_type, DOUBLE, "{}", t.name);
        t.raw_data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect()
    }

    #[test]
    fn a_residual_model_takes_the_target_and_the_pid_state_and_adds_the_pid_duty() {
        let pid = best_pid();
        let back = ModelProto::decode(encode(&residual_model(pid.clone())).as_slice()).expect("decodes");
        let g = back.graph.expect("graph");
        let names = |v: &[ValueInfoProto]| v.iter().map(|v| v.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&g.input), [INPUT, TARGET_INPUT, PID_INPUT]);
        assert_eq!(names(&g.output), [OUTPUT, PID_OUTPUT]);
        let typed = |v: &ValueInfoProto| {
            let t = v.r#type.as_ref().and_then(|t| t.tensor_type.as_ref()).expect("a tensor type");
            (t.elem_type, t.shape.as_ref().expect("shape").dim[1].dim_value)
        };
        assert_eq!(
            [&g.input[1], &g.input[2], &g.output[1]].map(typed),
            [(DOUBLE, Some(3)), (DOUBLE, Some(7)), (DOUBLE, Some(7))]
        );
        assert_eq!(typed(&g.output[0]), (FLOAT, Some(4)));
        // The network's linear output plus the PID's duty, then the clip.
        let n = g.node.len();
        let (add, clip) = (&g.node[n - 2], &g.node[n - 1]);
        assert_eq!(
            (add.op_type.as_str(), add.input.as_slice()),
            ("Add", &["pid.duty".to_owned(), "policy.fc2".to_owned()][..])
        );
        assert_eq!((clip.op_type.as_str(), clip.output.as_slice()), ("Clip", &[OUTPUT.to_owned()][..]));
        // The 40 bisection rounds, each choosing ok and too_much.
        let wheres = g.node.iter().filter(|n| n.name.starts_with("pid.mix.bisect") && n.op_type == "Where").count();
        assert_eq!(wheres, 80);
        let concat = g.node.iter().find(|n| n.op_type == "Concat").expect("the next state");
        assert_eq!(concat.output, [PID_OUTPUT]);
        let reduce = g.node.iter().find(|n| n.name == "pid.command_cut_any").expect("the cut's reduction");
        assert_eq!(reduce.attribute[0].ints, [1]);
        // The constants are the gains, in double.
        let g_ = &pid.gains;
        for (name, want) in [
            ("pid.kp", pid.gain(0).to_vec()),
            ("pid.ki", pid.gain(1).to_vec()),
            ("pid.kd", pid.gain(2).to_vec()),
            ("pid.integral_bound_high", pid.integral_bound_deg().to_vec()),
            ("pid.command_limit_high", g_.command_limit.expect("limited").to_vec()),
            ("pid.throttle", vec![0.300969]),
            ("pid.output_scale", vec![g_.output_scale]),
            ("pid.deg_per_rad", vec![1f64.to_degrees()]),
            ("pid.dt_s", vec![0.001]),
            ("pid.mixer.yaw", vec![1.0, -1.0, 1.0, -1.0]),
        ] {
            assert_eq!(doubles(initializer(&g, name)), want, "{name}");
        }
        let meta: Vec<(&str, &str)> = back.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
        assert!(meta.contains(&("eeac.residual", "pid")) && meta.contains(&("eeac.pid_state_dim", "7")), "{meta:?}");
        // Without a command limit there are no limit nodes.
        let mut free = pid.clone();
        free.gains.command_limit = None;
        let back = ModelProto::decode(encode(&residual_model(free)).as_slice()).expect("decodes");
        assert!(back.graph.expect("graph").node.iter().all(|n| !n.name.starts_with("pid.command_")));
        // A recurrent residual policy takes both states.
        let mut gru = gru_model(8, true);
        gru.residual = Some(pid);
        let g = ModelProto::decode(encode(&gru).as_slice()).expect("decodes").graph.expect("graph");
        assert_eq!(names(&g.input), [INPUT, STATE_INPUT, TARGET_INPUT, PID_INPUT]);
        assert_eq!(names(&g.output), [OUTPUT, STATE_OUTPUT, PID_OUTPUT]);
    }

    impl GraphProto {
        fn nodes_output_last(&self) -> &str {
            &self.node.last().expect("nodes").output[0]
        }
    }
}
