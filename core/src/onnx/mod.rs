//! ONNX export of a policy: the state encoding and its clip, the normalisation, the MLP and
//! `bound · tanh` in one graph (opset 17, dynamic batch), so a user's C++, Python or ROS node can
//! run the controller with any ONNX runtime and no visor code.
//!
//! The input is `state`, float64 `[batch, 6 + n]` in the outside layout `[f, f*, q]`; the
//! output is `action`, float32 `[batch, n]` (rad per step, or m for prismatic joints). The input
//! is double because `visor act` and the controllers form `f* − f` in f64 before rounding to f32:
//! features of hundreds of pixels would lose the last bits of a few-pixel error in f32, and the
//! exported graph must give `visor act`'s actions.

mod proto;

use prost::Message;

use crate::algo::{Policy, StateEncoding};
use crate::env::state_layout;
use crate::error::Result;
use proto::*;

/// ONNX IR version 8 is the one opset 17 came with; every runtime since 2022 reads it.
const IR_VERSION: i64 = 8;
const OPSET: i64 = 17;

struct Graph {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    count: usize,
}

impl Graph {
    fn name(&mut self, base: &str) -> String {
        self.count += 1;
        format!("{base}_{}", self.count)
    }

    fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.name(&op.to_lowercase());
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: format!("{op}_{}", self.count),
            op_type: op.into(),
            attribute: attrs,
        });
        out
    }

    fn floats(&mut self, name: &str, dims: &[i64], data: Vec<f32>) -> String {
        self.inits.push(TensorProto {
            dims: dims.to_vec(),
            data_type: data_type::FLOAT,
            float_data: data,
            name: name.into(),
            ..Default::default()
        });
        name.into()
    }

    fn ints(&mut self, name: &str, data: Vec<i64>) -> String {
        self.inits.push(TensorProto {
            dims: vec![data.len() as i64],
            data_type: data_type::INT64,
            int64_data: data,
            name: name.into(),
            ..Default::default()
        });
        name.into()
    }

    /// Columns `from..to` of a `[batch, k]` tensor.
    fn columns(&mut self, x: &str, from: i64, to: i64) -> String {
        let s = self.ints(&format!("cols_{from}_{to}_start"), vec![from]);
        let e = self.ints(&format!("cols_{from}_{to}_end"), vec![to]);
        let a = self.ints(&format!("cols_{from}_{to}_axis"), vec![1]);
        self.node("Slice", &[x, &s, &e, &a], vec![])
    }
}

fn int_attr(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: attribute_type::INT,
        i: v,
        ..Default::default()
    }
}

fn value_info(name: &str, elem: i32, width: usize, doc: &str) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor {
                elem_type: elem,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension {
                            value: Some(DimensionValue::DimParam("batch".into())),
                        },
                        Dimension {
                            value: Some(DimensionValue::DimValue(width as i64)),
                        },
                    ],
                }),
            }),
        }),
        doc_string: doc.into(),
    }
}

/// The policy as an ONNX `ModelProto`.
pub fn model(policy: &Policy) -> Result<ModelProto> {
    policy.validate()?;
    let s = policy.state_dim();
    let n = policy.action_dim();
    let mut g = Graph {
        nodes: Vec::new(),
        inits: Vec::new(),
        count: 0,
    };
    let to_float = || int_attr("to", data_type::FLOAT as i64);
    let x = match policy.input.encoding {
        StateEncoding::Raw => g.node("Cast", &["state"], vec![to_float()]),
        StateEncoding::Error => {
            let f = g.columns("state", 0, 3);
            let target = g.columns("state", 3, 6);
            let q = g.columns("state", 6, s as i64);
            let e64 = g.node("Sub", &[&target, &f], vec![]);
            let mut e = g.node("Cast", &[&e64], vec![to_float()]);
            if policy.input.error_clip.is_finite() {
                // k = min(1, clip / ‖e‖): 1 inside the clip (e unchanged, as visor's `if`), the
                // shortening factor outside it; ‖e‖ = 0 gives inf and so 1.
                let sq = g.node("Mul", &[&e, &e], vec![]);
                let axes = g.ints("sum_axes", vec![1]);
                let ss = g.node("ReduceSum", &[&sq, &axes], vec![int_attr("keepdims", 1)]);
                let norm = g.node("Sqrt", &[&ss], vec![]);
                let clip = g.floats("error_clip", &[], vec![policy.input.error_clip]);
                let one = g.floats("one", &[], vec![1.0]);
                let k = g.node("Div", &[&clip, &norm], vec![]);
                let k = g.node("Min", &[&k, &one], vec![]);
                e = g.node("Mul", &[&e, &k], vec![]);
            }
            let f32_ = g.node("Cast", &[&f], vec![to_float()]);
            let q32 = g.node("Cast", &[&q], vec![to_float()]);
            g.node("Concat", &[&f32_, &e, &q32], vec![int_attr("axis", 1)])
        }
    };
    let mean = g.floats("obs_mean", &[s as i64], policy.norm.mean.clone());
    let std = g.floats("obs_std", &[s as i64], policy.norm.std.clone());
    let centred = g.node("Sub", &[&x, &mean], vec![]);
    let mut h = g.node("Div", &[&centred, &std], vec![]);
    let last = policy.layers.len() - 1;
    for (i, l) in policy.layers.iter().enumerate() {
        // Gemm with transB: PyTorch's [out, in] weight as stored.
        let w = g.floats(
            &format!("layer{i}.weight"),
            &[l.out as i64, l.inp as i64],
            l.weight.clone(),
        );
        let b = g.floats(&format!("layer{i}.bias"), &[l.out as i64], l.bias.clone());
        let z = g.node("Gemm", &[&h, &w, &b], vec![int_attr("transB", 1)]);
        h = g.node(if i < last { "Relu" } else { "Tanh" }, &[&z], vec![]);
    }
    let bound = g.floats("action_bound", &[], vec![policy.action_bound]);
    g.nodes.push(NodeProto {
        input: vec![h, bound],
        output: vec!["action".into()],
        name: "Mul_action".into(),
        op_type: "Mul".into(),
        attribute: vec![],
    });

    let rig = &policy.rig;
    let meta = [
        ("arm", rig.arm.name.clone()),
        ("state_layout", state_layout(n)),
        ("state_dim", s.to_string()),
        ("action_dim", n.to_string()),
        ("action_bound", policy.action_bound.to_string()),
        (
            "encoding",
            match policy.input.encoding {
                StateEncoding::Raw => "raw".into(),
                StateEncoding::Error => "error".into(),
            },
        ),
        ("error_clip", policy.input.error_clip.to_string()),
        ("algo", format!("{:?}", policy.config.algo).to_lowercase()),
        ("training_steps", policy.step.to_string()),
        (
            "rig",
            serde_json::to_string(rig)
                .map_err(|e| crate::error::Error::config("rig", e.to_string()))?,
        ),
    ];
    Ok(ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "visor".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: String::new(),
        model_version: 1,
        doc_string: format!(
            "visor policy for arm `{}`: state [{}] (float64) -> action (float32, rad per step)",
            rig.arm.name,
            state_layout(n)
        ),
        graph: Some(GraphProto {
            node: g.nodes,
            name: "visor_policy".into(),
            initializer: g.inits,
            doc_string: String::new(),
            input: vec![value_info(
                "state",
                data_type::DOUBLE,
                s,
                &format!(
                    "[{}]: features (px, px, mm), target features, controlled joints",
                    state_layout(n)
                ),
            )],
            output: vec![value_info(
                "action",
                data_type::FLOAT,
                n,
                "joint increments, |a| <= action_bound",
            )],
        }),
        metadata_props: meta
            .into_iter()
            .map(|(k, v)| StringStringEntryProto {
                key: k.into(),
                value: v,
            })
            .collect(),
    })
}

/// The policy as ONNX bytes.
pub fn to_bytes(policy: &Policy) -> Result<Vec<u8>> {
    Ok(model(policy)?.encode_to_vec())
}

/// Writes the policy as an ONNX file (atomically: an interrupted export leaves no torn file).
pub fn save(policy: &Policy, path: &std::path::Path) -> Result<()> {
    crate::fsutil::atomic_write(path, &to_bytes(policy)?)
}
