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
//! # Format
//!
//! Only opset 13 operators of the default domain are used (`Sub`, `Mul`,
//! `Clip`, `Gemm`, `Tanh`, `Sigmoid`, and for a recurrent policy `GRU`,
//! `Unsqueeze`, `Squeeze`), in IR version 7, which every ONNX runtime since
//! 2020 reads. The model's `metadata_props` carry the source
//! checkpoint's step, policy version, run id and tensor digest, the head,
//! and the observation layout.
//!
//! The protobuf messages below are the subset of `onnx.proto` (ONNX 1.8+,
//! `onnx/onnx.proto` in the ONNX repository) that such a model needs, with
//! that file's field numbers; prost encodes them. Fields left at their
//! defaults are not written, which is what `onnx.proto`'s optional fields
//! mean by absent.

use prost::Message;

use super::model::{GruLayer, PolicyModel, gate_block};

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

/// `onnx.proto`'s `AttributeProto`, integer attributes only.
#[derive(Clone, PartialEq, Message)]
struct AttributeProto {
    /// Attribute name.
    #[prost(string, tag = "1")]
    name: String,
    /// Integer value.
    #[prost(int64, tag = "3")]
    i: i64,
    /// Which value field is set (`AttributeType`).
    #[prost(int32, tag = "20")]
    r#type: i32,
}

/// `AttributeProto.AttributeType.INT`.
const ATTRIBUTE_INT: i32 = 2;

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
    let dims = vec![
        Dimension { dim_value: None, dim_param: Some("N".into()) },
        Dimension { dim_value: Some(width as i64), dim_param: None },
    ];
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type: FLOAT, shape: Some(TensorShapeProto { dim: dims }) }),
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
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: outputs.iter().map(|s| (*s).to_owned()).collect(),
            name: name.to_owned(),
            op_type: op.to_owned(),
            attribute: attributes
                .iter()
                .map(|&(n, i)| AttributeProto { name: n.to_owned(), i, r#type: ATTRIBUTE_INT })
                .collect(),
        });
    }

    /// Adds a constant and returns its name.
    fn constant(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        self.initializers.push(tensor(name, dims, data));
        name.to_owned()
    }

    /// Adds an `int64` constant and returns its name.
    fn constant_i64(&mut self, name: &str, dims: &[usize], data: &[i64]) -> String {
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: INT64,
            name: name.to_owned(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        name.to_owned()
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

    use super::super::model::tests::{gru_model, model};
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

    impl GraphProto {
        fn nodes_output_last(&self) -> &str {
            &self.node.last().expect("nodes").output[0]
        }
    }
}
