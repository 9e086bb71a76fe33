//! `mavtrack export-onnx`: a policy as an ONNX graph (opset [`OPSET`], IR version
//! [`IR_VERSION`]) computing what [`super::vehicle_action`] does, for a batch:
//!
//! ```text
//! obs [batch, obs_dim] -> (Gemm -> Relu) x hidden layers -> Gemm (mean head, 4 columns)
//!   -> Tanh -> Mul(scale) -> Sub(trim) -> Clip(-1, 1) -> action [batch, 4]
//! ```
//!
//! The messages are the ONNX protobuf schema of the `onnx-protobuf` crate, encoded by
//! `protobuf`; the contract travels in the model's `doc_string`.

use super::contract;
use crate::sac::policy::Policy;
use crate::sac::squash::ACT;
use anyhow::{ensure, Result};
use onnx_protobuf::tensor_proto::DataType;
use onnx_protobuf::tensor_shape_proto::{dimension, Dimension};
use onnx_protobuf::{
    type_proto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto,
};
use protobuf::MessageField;
use std::path::Path;

/// The ONNX operator set the graph uses (Clip takes its bounds as inputs from opset 11).
pub const OPSET: i64 = 13;
/// The ONNX IR version of that operator set.
pub const IR_VERSION: i64 = 7;
/// Name of the graph's input.
pub const INPUT: &str = "obs";
/// Name of the graph's output.
pub const OUTPUT: &str = "action";

/// A float tensor initializer.
fn tensor(name: &str, dims: &[usize], values: &[f32]) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.into();
    t.dims = dims.iter().map(|&d| d as i64).collect();
    t.data_type = DataType::FLOAT as i32;
    t.float_data = values.to_vec();
    t
}

/// A node `op(inputs) -> output`.
fn node(op: &str, inputs: &[&str], output: &str) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.into();
    n.name = output.into();
    n.input = inputs.iter().map(|s| s.to_string()).collect();
    n.output = vec![output.into()];
    n
}

/// A float tensor value `[batch, width]`.
fn batch_value(name: &str, width: usize) -> ValueInfoProto {
    let dim = |v: dimension::Value| {
        let mut d = Dimension::new();
        d.value = Some(v);
        d
    };
    let mut shape = TensorShapeProto::new();
    shape.dim = vec![
        dim(dimension::Value::DimParam("batch".into())),
        dim(dimension::Value::DimValue(width as i64)),
    ];
    let mut t = type_proto::Tensor::new();
    t.elem_type = DataType::FLOAT as i32;
    t.shape = MessageField::some(shape);
    let mut ty = TypeProto::new();
    ty.value = Some(type_proto::Value::TensorType(t));
    let mut v = ValueInfoProto::new();
    v.name = name.into();
    v.type_ = MessageField::some(ty);
    v
}

/// The policy as an ONNX model.
pub fn model(policy: &Policy) -> Result<ModelProto> {
    let mlp = &policy.actor;
    ensure!(
        mlp.params.iter().all(|x| x.is_finite()),
        "the policy's actor has a non-finite parameter: nothing to export"
    );
    let mut g = GraphProto::new();
    g.name = "mavtrack_policy".into();
    let layers = super::mean_head_layers(policy);
    let mut x = INPUT.to_string();
    for (l, (n_in, n_out, w, b)) in layers.iter().enumerate() {
        let last = l + 1 == layers.len();
        let (wn, bn) = (format!("W{l}"), format!("B{l}"));
        g.initializer.push(tensor(&wn, &[*n_in, *n_out], w));
        g.initializer.push(tensor(&bn, &[*n_out], b));
        let z = if last {
            "mu".to_string()
        } else {
            format!("z{l}")
        };
        g.node.push(node("Gemm", &[&x, &wn, &bn], &z));
        if !last {
            let h = format!("h{}", l + 1);
            g.node.push(node("Relu", &[&z], &h));
            x = h;
        }
    }
    let m = &policy.meta;
    g.initializer.push(tensor("scale", &[ACT], &m.action_scale));
    g.initializer.push(tensor("trim", &[ACT], &m.action_trim));
    g.initializer.push(tensor("lo", &[], &[-1.0]));
    g.initializer.push(tensor("hi", &[], &[1.0]));
    g.node.push(node("Tanh", &["mu"], "squashed"));
    g.node.push(node("Mul", &["squashed", "scale"], "scaled"));
    g.node.push(node("Sub", &["scaled", "trim"], "trimmed"));
    g.node.push(node("Clip", &["trimmed", "lo", "hi"], OUTPUT));
    g.input.push(batch_value(INPUT, mlp.input_dim()));
    g.output.push(batch_value(OUTPUT, ACT));

    let mut model = ModelProto::new();
    model.ir_version = IR_VERSION;
    model.producer_name = "mavtrack".into();
    model.producer_version = env!("CARGO_PKG_VERSION").into();
    model.doc_string = contract::describe(policy).join("\n");
    let mut opset = OperatorSetIdProto::new();
    opset.version = OPSET;
    model.opset_import.push(opset);
    model.graph = MessageField::some(g);
    Ok(model)
}

/// Write the policy as an ONNX file (atomically).
pub fn export_onnx(policy: &Policy, path: &Path) -> Result<()> {
    let bytes = model(policy)?.write_to_bytes()?;
    crate::store::atomic_write(path, &bytes)
}
