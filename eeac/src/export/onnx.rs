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
//! Only opset 13 operators of the default domain are used (`Sub`, `Mul`,
//! `Clip`, `Gemm`, `Tanh`, `Sigmoid`), in IR version 7, which every ONNX
//! runtime since 2020 reads. The model's `metadata_props` carry the source
//! checkpoint's step, policy version, run id and tensor digest, the head,
//! and the observation layout.
//!
//! The protobuf messages below are the subset of `onnx.proto` (ONNX 1.8+,
//! `onnx/onnx.proto` in the ONNX repository) that such a model needs, with
//! that file's field numbers; prost encodes them. Fields left at their
//! defaults are not written, which is what `onnx.proto`'s optional fields
//! mean by absent.

use prost::Message;

use super::model::PolicyModel;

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
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![name.to_owned()],
            name: name.to_owned(),
            op_type: op.to_owned(),
            attribute: attributes
                .iter()
                .map(|&(n, i)| AttributeProto { name: n.to_owned(), i, r#type: ATTRIBUTE_INT })
                .collect(),
        });
        name.to_owned()
    }

    /// Adds a constant and returns its name.
    fn constant(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        self.initializers.push(tensor(name, dims, data));
        name.to_owned()
    }

    /// `Clip(x, lo, hi)` with scalar bounds named after the node.
    fn clip(&mut self, name: &str, x: &str, lo: f32, hi: f32) -> String {
        let lo = self.constant(&format!("{name}.min"), &[], &[lo]);
        let hi = self.constant(&format!("{name}.max"), &[], &[hi]);
        self.node(name, "Clip", &[x, &lo, &hi], &[])
    }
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

    let graph = GraphProto {
        node: b.nodes,
        name: "eeac_policy".into(),
        initializer: b.initializers,
        doc_string: model.describe(),
        input: vec![batch_value(INPUT, dim, &model.obs_layout())],
        output: vec![batch_value(
            OUTPUT,
            4,
            "PWM duty per motor (1 front-left, 2 front-right, 3 rear-right, 4 rear-left), in [0, 1]",
        )],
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

    use super::super::model::tests::model;
    use super::*;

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
