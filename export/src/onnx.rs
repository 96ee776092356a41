//! A small ONNX graph builder over the prost messages of `tract_onnx::pb`.
//!
//! Hand-written because no maintained Rust crate writes ONNX; tract's own
//! generated protobuf types are reused so the bytes we write are exactly what
//! tract parses. Names are generated (`<prefix>_<n>`) so the graph builders
//! only pass values around.

use prost::Message;
use tract_onnx::pb;

/// ONNX opset the exporter targets: 17 is the first with `LayerNormalization`,
/// and is fully supported by tract-onnx 0.23 (axes of `ReduceMean` are still
/// an attribute at 17).
pub const OPSET: i64 = 17;
/// ONNX IR version matching opset 17.
pub const IR_VERSION: i64 = 8;

/// One dimension of a graph input/output: fixed or symbolic.
#[derive(Debug, Clone)]
pub enum IoDim {
    /// Fixed size.
    Fixed(usize),
    /// Symbolic size (e.g. `"Q"`).
    Symbol(String),
}

impl From<&neat_models::contract::Dim> for IoDim {
    fn from(d: &neat_models::contract::Dim) -> Self {
        match d {
            neat_models::contract::Dim::Fixed(n) => IoDim::Fixed(*n),
            neat_models::contract::Dim::Symbol(s) => IoDim::Symbol(s.clone()),
        }
    }
}

/// Builds one ONNX graph node by node.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    inputs: Vec<pb::ValueInfoProto>,
    outputs: Vec<pb::ValueInfoProto>,
    counter: usize,
}

/// An attribute value of a node.
#[derive(Debug, Clone)]
pub enum Attr {
    /// Integer.
    Int(i64),
    /// Integer list.
    Ints(Vec<i64>),
    /// Float.
    Float(f32),
}

fn value_info(name: &str, dims: &[IoDim]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{dimension::Value, Dimension};
    let dim = dims
        .iter()
        .map(|d| Dimension {
            denotation: String::new(),
            value: Some(match d {
                IoDim::Fixed(n) => Value::DimValue(*n as i64),
                IoDim::Symbol(s) => Value::DimParam(s.clone()),
            }),
        })
        .collect();
    pb::ValueInfoProto {
        name: name.to_string(),
        r#type: Some(pb::TypeProto {
            denotation: String::new(),
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
        }),
        doc_string: String::new(),
    }
}

impl GraphBuilder {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    /// Declares a float32 graph input.
    pub fn input(&mut self, name: &str, dims: &[IoDim]) -> String {
        self.inputs.push(value_info(name, dims));
        name.to_string()
    }

    /// Declares `value` as a float32 graph output named `name` (an Identity
    /// node renames it when needed).
    pub fn output(&mut self, value: &str, name: &str, dims: &[IoDim]) {
        if value != name {
            self.nodes.push(pb::NodeProto {
                input: vec![value.to_string()],
                output: vec![name.to_string()],
                name: format!("out_{name}"),
                op_type: "Identity".into(),
                ..Default::default()
            });
        }
        self.outputs.push(value_info(name, dims));
    }

    /// Adds a float32 initializer; returns its name.
    pub fn f32_const(&mut self, prefix: &str, shape: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        let name = self.fresh(prefix);
        self.initializers.push(pb::TensorProto {
            dims: shape.iter().map(|&d| d as i64).collect(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            name: name.clone(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    fn raw_const(&mut self, prefix: &str, shape: &[usize], dt: i32, raw_data: Vec<u8>) -> String {
        let name = self.fresh(prefix);
        self.initializers.push(pb::TensorProto {
            dims: shape.iter().map(|&d| d as i64).collect(),
            data_type: dt,
            name: name.clone(),
            raw_data,
            ..Default::default()
        });
        name
    }

    /// Adds an int8 initializer (quantised weights); returns its name.
    pub fn i8_const(&mut self, prefix: &str, shape: &[usize], data: &[i8]) -> String {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        let raw = data.iter().map(|v| v.to_le_bytes()[0]).collect();
        self.raw_const(prefix, shape, pb::tensor_proto::DataType::Int8 as i32, raw)
    }

    /// Adds a uint8 initializer (activation zero points); returns its name.
    pub fn u8_const(&mut self, prefix: &str, shape: &[usize], data: &[u8]) -> String {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        self.raw_const(
            prefix,
            shape,
            pb::tensor_proto::DataType::Uint8 as i32,
            data.to_vec(),
        )
    }

    /// Adds a float32 scalar-like constant of shape `shape` filled with `v`.
    pub fn f32_fill(&mut self, prefix: &str, shape: &[usize], v: f32) -> String {
        let n = shape.iter().product();
        self.f32_const(prefix, shape, &vec![v; n])
    }

    /// Adds an int64 initializer (shapes, axes); returns its name.
    pub fn i64_const(&mut self, prefix: &str, data: &[i64]) -> String {
        let name = self.fresh(prefix);
        self.initializers.push(pb::TensorProto {
            dims: vec![data.len() as i64],
            data_type: pb::tensor_proto::DataType::Int64 as i32,
            name: name.clone(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// Adds a node with one output; returns the output name.
    pub fn node(&mut self, op: &str, inputs: &[&str], attrs: &[(&str, Attr)]) -> String {
        let out = self.fresh(&op.to_lowercase());
        let attribute = attrs
            .iter()
            .map(|(name, a)| {
                use pb::attribute_proto::AttributeType as T;
                let mut p = pb::AttributeProto {
                    name: name.to_string(),
                    ..Default::default()
                };
                match a {
                    Attr::Int(i) => {
                        p.i = *i;
                        p.r#type = T::Int as i32;
                    }
                    Attr::Ints(v) => {
                        p.ints = v.clone();
                        p.r#type = T::Ints as i32;
                    }
                    Attr::Float(f) => {
                        p.f = *f;
                        p.r#type = T::Float as i32;
                    }
                }
                p
            })
            .collect();
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: out.clone(),
            op_type: op.to_string(),
            attribute,
            ..Default::default()
        });
        out
    }

    /// `a + b` (numpy broadcasting).
    pub fn add(&mut self, a: &str, b: &str) -> String {
        self.node("Add", &[a, b], &[])
    }

    /// `a - b`.
    pub fn sub(&mut self, a: &str, b: &str) -> String {
        self.node("Sub", &[a, b], &[])
    }

    /// `a * b`.
    pub fn mul(&mut self, a: &str, b: &str) -> String {
        self.node("Mul", &[a, b], &[])
    }

    /// `a / b`.
    pub fn div(&mut self, a: &str, b: &str) -> String {
        self.node("Div", &[a, b], &[])
    }

    /// `max(x, 0)`.
    pub fn relu(&mut self, x: &str) -> String {
        self.node("Relu", &[x], &[])
    }

    /// Batched matrix product (numpy semantics).
    pub fn matmul(&mut self, a: &str, b: &str) -> String {
        self.node("MatMul", &[a, b], &[])
    }

    /// Reshape to a fixed shape (`0` copies, `-1` infers).
    pub fn reshape(&mut self, x: &str, shape: &[i64]) -> String {
        let s = self.i64_const("shape", shape);
        self.node("Reshape", &[x, &s], &[])
    }

    /// Axis permutation.
    pub fn transpose(&mut self, x: &str, perm: &[i64]) -> String {
        self.node("Transpose", &[x], &[("perm", Attr::Ints(perm.to_vec()))])
    }

    /// `x[start..end]` along `axis` (negative axes count from the end).
    pub fn slice(&mut self, x: &str, axis: i64, start: i64, end: i64) -> String {
        let s = self.i64_const("starts", &[start]);
        let e = self.i64_const("ends", &[end]);
        let a = self.i64_const("axes", &[axis]);
        self.node("Slice", &[x, &s, &e, &a], &[])
    }

    /// Concatenation of `xs` along `axis`.
    pub fn concat(&mut self, xs: &[&str], axis: i64) -> String {
        self.node("Concat", xs, &[("axis", Attr::Int(axis))])
    }

    /// 2-D convolution `x * w + b` with square kernel `k`, equal strides and
    /// symmetric padding; `w` (`[K, C, k, k]`) and `b` (`[K]`) become initializers.
    // One argument per ONNX Conv attribute or operand; a parameter struct would
    // only rename them at the three call sites.
    #[allow(clippy::too_many_arguments)]
    pub fn conv2d(
        &mut self,
        prefix: &str,
        x: &str,
        w: &[f32],
        w_shape: &[usize],
        b: &[f32],
        stride: i64,
        pad: i64,
    ) -> String {
        let wn = self.f32_const(&format!("{prefix}_w"), w_shape, w);
        let bn = self.f32_const(&format!("{prefix}_b"), &[w_shape[0]], b);
        let k = w_shape[2] as i64;
        self.node(
            "Conv",
            &[x, &wn, &bn],
            &[
                ("kernel_shape", Attr::Ints(vec![k, k])),
                ("strides", Attr::Ints(vec![stride, stride])),
                ("pads", Attr::Ints(vec![pad, pad, pad, pad])),
            ],
        )
    }

    /// Softmax over `axis`.
    pub fn softmax(&mut self, x: &str, axis: i64) -> String {
        self.node("Softmax", &[x], &[("axis", Attr::Int(axis))])
    }

    /// `x @ w^T + b` for a PyTorch-layout weight `[out, in]` (given flat) and optional bias.
    pub fn linear(
        &mut self,
        prefix: &str,
        x: &str,
        w_out_in: &[f32],
        out: usize,
        inp: usize,
        bias: Option<&[f32]>,
    ) -> String {
        let wt = transpose2(w_out_in, out, inp);
        let w = self.f32_const(&format!("{prefix}_w"), &[inp, out], &wt);
        let y = self.matmul(x, &w);
        match bias {
            Some(b) => {
                let b = self.f32_const(&format!("{prefix}_b"), &[out], b);
                self.add(&y, &b)
            }
            None => y,
        }
    }

    /// Serialises the graph as an ONNX model (opset [`OPSET`]).
    pub fn finish(self, graph_name: &str, producer_version: &str) -> Vec<u8> {
        let model = pb::ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            producer_name: "neat-export".into(),
            producer_version: producer_version.into(),
            graph: Some(pb::GraphProto {
                node: self.nodes,
                name: graph_name.into(),
                initializer: self.initializers,
                input: self.inputs,
                output: self.outputs,
                ..Default::default()
            }),
            ..Default::default()
        };
        model.encode_to_vec()
    }
}

/// Transposes a row-major `[rows, cols]` matrix.
pub fn transpose2(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; m.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = m[r * cols + c];
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    #[test]
    fn tiny_graph_round_trips_through_tract() {
        let mut g = GraphBuilder::new();
        let x = g.input(
            "x",
            &[IoDim::Fixed(1), IoDim::Symbol("Q".into()), IoDim::Fixed(2)],
        );
        // y = relu(x @ W^T + b), W = [[1, 2], [3, 4], [-1, 0]]
        let y = g.linear(
            "l",
            &x,
            &[1., 2., 3., 4., -1., 0.],
            3,
            2,
            Some(&[0.5, 0., 0.]),
        );
        let y = g.relu(&y);
        g.output(
            &y,
            "y",
            &[IoDim::Fixed(1), IoDim::Symbol("Q".into()), IoDim::Fixed(3)],
        );
        let bytes = g.finish("t", "0");
        let model = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .unwrap()
            .with_input_fact(0, f32::fact([1, 2, 2]).into())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let x = tract_ndarray::arr3(&[[[1.0f32, 1.0], [2.0, -1.0]]]).into_tensor();
        let out = model.run(tvec!(x.into())).unwrap();
        let v = out[0].to_plain_array_view::<f32>().unwrap();
        assert_eq!(v.as_slice().unwrap(), &[3.5, 7., 0., 0.5, 2., 0.]);
    }
}
