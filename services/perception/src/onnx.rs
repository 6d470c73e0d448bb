//! The trained [`UNet`] as an ONNX model (opset 13), so that a clinic can run the shipped network
//! with any ONNX runtime (`aorta perception export --onnx`).
//!
//! The graph is the one [`crate::engine`] builds for tract, node for node: standardisation
//! `(x − 0.35)·4`, the space-to-depth stem as Reshape → Transpose → Reshape, each 3×3
//! convolution (zero padding 1) followed by Relu, 2×2 max pooling, nearest ×2 up-sampling as
//! Reshape → Expand → Reshape, channel Concat with the skip, the 1×1 head and depth-to-space.
//! There is no batch norm to fold. The input `frame` is `[1, 1, N, N]` grey intensities in
//! [0, 1] (the frame resampled bilinearly to N, as [`crate::segment::resample_into`] does); the
//! output `logits` is `[1, 1, N, N]` log-odds of "aorta (lumen + wall)": probability =
//! sigmoid(logits), and the service calls a pixel aorta at probability ≥ 0.5 (logit ≥ 0).
//!
//! The protobuf types are tract-onnx's prost-generated `onnx.proto` ([`tract_onnx::pb`]).

use burn::nn::conv::Conv2d;
use prost::Message;
use tract_onnx::pb;
use tract_onnx::pb::tensor_proto::DataType;

use crate::error::PerceptionError;
use crate::model::{ConvBlock, UNet, UNetConfig};

/// ONNX operator set of the exported graph (every op used is unchanged from 13 to 21).
pub const ONNX_OPSET: i64 = 13;
/// ONNX IR version written (IR 7 is the one that goes with opset 13).
pub const ONNX_IR_VERSION: i64 = 7;
/// Name of the graph input: `[1, 1, N, N]` float intensities in [0, 1].
pub const INPUT_NAME: &str = "frame";
/// Name of the graph output: `[1, 1, N, N]` float logits.
pub const OUTPUT_NAME: &str = "logits";

/// What an exported model holds, for the CLI's report.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OnnxSummary {
    /// Graph inputs: name and shape.
    pub inputs: Vec<(String, Vec<i64>)>,
    /// Graph outputs: name and shape.
    pub outputs: Vec<(String, Vec<i64>)>,
    /// Number of graph nodes (operators).
    pub nodes: usize,
    /// Number of initializers (weights, biases, constants).
    pub initializers: usize,
    /// Learned parameters (convolution weights and biases).
    pub parameters: usize,
    /// Operator set.
    pub opset: i64,
}

/// The graph being built: nodes and initializers in topological order.
struct Graph {
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    parameters: usize,
}

fn int_attr(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn ints_attr(name: &str, ints: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: ints.to_vec(),
        ..Default::default()
    }
}

fn to_i64(v: &[usize]) -> Vec<i64> {
    v.iter().map(|&d| d as i64).collect()
}

fn value_info(name: &str, shape: &[i64]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension};
    let dim = shape.iter().map(|&d| Dimension { value: Some(dimension::Value::DimValue(d)), ..Default::default() });
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim: dim.collect() }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl Graph {
    /// A node `op` named `name` whose single output is also called `name`.
    fn node(&mut self, op: &str, name: &str, inputs: &[&str], attribute: Vec<pb::AttributeProto>) -> String {
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![name.into()],
            name: name.into(),
            op_type: op.into(),
            attribute,
            ..Default::default()
        });
        name.into()
    }

    /// A float initializer (little-endian `raw_data`, as ONNX specifies).
    fn floats(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        self.initializers.push(pb::TensorProto {
            dims: to_i64(dims),
            data_type: DataType::Float as i32,
            name: name.into(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name.into()
    }

    /// A 1-D int64 initializer (shapes of Reshape and Expand).
    fn shape(&mut self, name: &str, values: &[usize]) -> String {
        self.initializers.push(pb::TensorProto {
            dims: vec![values.len() as i64],
            data_type: DataType::Int64 as i32,
            name: name.into(),
            raw_data: values.iter().flat_map(|&v| (v as i64).to_le_bytes()).collect(),
            ..Default::default()
        });
        name.into()
    }

    fn reshape(&mut self, name: &str, x: &str, shape: &[usize]) -> String {
        let s = self.shape(&format!("{name}.shape"), shape);
        self.node("Reshape", name, &[x, &s], vec![])
    }

    fn transpose(&mut self, name: &str, x: &str, perm: &[i64]) -> String {
        self.node("Transpose", name, &[x], vec![ints_attr("perm", perm)])
    }

    /// A burn convolution (`[out, in, k, k]` weights, zero padding (k − 1)/2, stride 1) and
    /// optionally its Relu.
    fn conv(&mut self, name: &str, x: &str, conv: &Conv2d, relu: bool) -> Result<String, PerceptionError> {
        let w = conv.weight.val();
        let [o, i, kh, kw] = w.dims();
        let weights = w.into_data().try_to_vec::<f32>().map_err(|e| export_err(format!("{name} weights: {e:?}")))?;
        let bias = match &conv.bias {
            Some(b) => {
                b.val().into_data().try_to_vec::<f32>().map_err(|e| export_err(format!("{name} bias: {e:?}")))?
            }
            None => vec![0.0; o],
        };
        self.parameters += weights.len() + bias.len();
        let weights = self.floats(&format!("{name}.kernel"), &[o, i, kh, kw], &weights);
        let bias = self.floats(&format!("{name}.bias"), &[o], &bias);
        let (ph, pw) = ((kh as i64 - 1) / 2, (kw as i64 - 1) / 2);
        let y = self.node(
            "Conv",
            name,
            &[x, &weights, &bias],
            vec![
                ints_attr("kernel_shape", &[kh as i64, kw as i64]),
                ints_attr("pads", &[ph, pw, ph, pw]),
                ints_attr("strides", &[1, 1]),
                ints_attr("dilations", &[1, 1]),
                int_attr("group", 1),
            ],
        );
        Ok(if relu { self.node("Relu", &format!("{name}.relu"), &[&y], vec![]) } else { y })
    }

    fn block(&mut self, name: &str, x: &str, b: &ConvBlock) -> Result<String, PerceptionError> {
        let y = self.conv(&format!("{name}.conv1"), x, &b.conv1, true)?;
        self.conv(&format!("{name}.conv2"), &y, &b.conv2, true)
    }
}

/// Output channels of a block (its second convolution's `[out, in, k, k]` weights).
fn out_channels(b: &ConvBlock) -> usize {
    b.conv2.weight.val().dims()[0]
}

fn export_err(reason: String) -> PerceptionError {
    PerceptionError::Frame(format!("ONNX export: {reason}"))
}

/// Builds the ONNX model of `net` (configuration `config`) for `n`×`n` frames; `n` must be a
/// multiple of [`UNetConfig::size_multiple`].
pub fn to_onnx(net: &UNet, config: &UNetConfig, n: usize) -> Result<(pb::ModelProto, OnnxSummary), PerceptionError> {
    let f = net.stem_factor;
    if n == 0 || !n.is_multiple_of(config.size_multiple()) {
        return Err(export_err(format!("input side {n} px is not a positive multiple of {}", config.size_multiple())));
    }
    let mut g = Graph { nodes: Vec::new(), initializers: Vec::new(), parameters: 0 };
    let shift = g.floats("shift", &[1, 1, 1, 1], &[0.35]);
    let gain = g.floats("gain", &[1, 1, 1, 1], &[4.0]);
    let x = g.node("Sub", "centre", &[INPUT_NAME, &shift], vec![]);
    let mut x = g.node("Mul", "scale", &[&x, &gain], vec![]);
    let h = n / f;
    if f > 1 {
        // [1,1,N,N] → [1,1,h,f,h,f] → [1,1,f,f,h,h] → [1,f²,h,h], as `model::space_to_depth`.
        x = g.reshape("s2d.split", &x, &[1, 1, h, f, h, f]);
        x = g.transpose("s2d.move", &x, &[0, 1, 3, 5, 2, 4]);
        x = g.reshape("s2d.merge", &x, &[1, f * f, h, h]);
    }
    let mut skips = Vec::new();
    let mut side = h;
    for (l, b) in net.encoder.iter().enumerate() {
        let y = g.block(&format!("enc{l}"), &x, b)?;
        skips.push((y.clone(), side));
        x = g.node(
            "MaxPool",
            &format!("pool{l}"),
            &[&y],
            vec![ints_attr("kernel_shape", &[2, 2]), ints_attr("strides", &[2, 2]), ints_attr("pads", &[0, 0, 0, 0])],
        );
        side /= 2;
    }
    x = g.block("bottleneck", &x, &net.bottleneck)?;
    let mut channels = out_channels(&net.bottleneck);
    for (l, b) in net.decoder.iter().enumerate() {
        let (skip, skip_side) = skips.pop().ok_or_else(|| export_err("decoder deeper than encoder".into()))?;
        // Nearest ×2: [1,C,s,s] → [1,C,s,1,s,1] → expand [1,C,s,2,s,2] → [1,C,2s,2s].
        let up = format!("up{l}");
        let u = g.reshape(&format!("{up}.a"), &x, &[1, channels, side, 1, side, 1]);
        let to = g.shape(&format!("{up}.broadcast.shape"), &[1, channels, side, 2, side, 2]);
        let u = g.node("Expand", &format!("{up}.broadcast"), &[&u, &to], vec![]);
        let u = g.reshape(&format!("{up}.merge"), &u, &[1, channels, skip_side, skip_side]);
        side = skip_side;
        let cat = g.node("Concat", &format!("cat{l}"), &[&u, &skip], vec![int_attr("axis", 1)]);
        x = g.block(&format!("dec{l}"), &cat, b)?;
        channels = out_channels(b);
    }
    x = g.conv("head", &x, &net.head, false)?;
    if f > 1 {
        // [1,f²,h,h] → [1,1,f,f,h,h] → [1,1,h,f,h,f] → [1,1,N,N], as `model::depth_to_space`.
        x = g.reshape("d2s.split", &x, &[1, 1, f, f, h, h]);
        x = g.transpose("d2s.move", &x, &[0, 1, 4, 2, 5, 3]);
        x = g.reshape("d2s.merge", &x, &[1, 1, n, n]);
    }
    // The last node's output is the graph output.
    let last = g.nodes.last_mut().ok_or_else(|| export_err("empty graph".into()))?;
    for o in last.output.iter_mut().filter(|o| **o == x) {
        *o = OUTPUT_NAME.into();
    }
    let io_shape = vec![1, 1, n as i64, n as i64];
    let summary = OnnxSummary {
        inputs: vec![(INPUT_NAME.into(), io_shape.clone())],
        outputs: vec![(OUTPUT_NAME.into(), io_shape.clone())],
        nodes: g.nodes.len(),
        initializers: g.initializers.len(),
        parameters: g.parameters,
        opset: ONNX_OPSET,
    };
    let meta = |key: &str, value: String| pb::StringStringEntryProto { key: key.into(), value };
    let model = pb::ModelProto {
        ir_version: ONNX_IR_VERSION,
        opset_import: vec![pb::OperatorSetIdProto { domain: String::new(), version: ONNX_OPSET }],
        producer_name: "aorta".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: format!(
            "aorta compact U-Net ({config:?}). Input `{INPUT_NAME}`: [1,1,{n},{n}] grey intensities in [0,1] \
             (the B-mode frame resampled bilinearly to {n}x{n}). Output `{OUTPUT_NAME}`: [1,1,{n},{n}] \
             log-odds of aorta (lumen + wall); probability = sigmoid(logits), aorta at probability >= 0.5."
        ),
        metadata_props: vec![
            meta("aorta.base_channels", config.base_channels.to_string()),
            meta("aorta.depth", config.depth.to_string()),
            meta("aorta.stem_factor", config.stem_factor.to_string()),
            meta("aorta.input_size", n.to_string()),
        ],
        graph: Some(pb::GraphProto {
            node: g.nodes,
            name: "aorta_unet".into(),
            initializer: g.initializers,
            input: vec![value_info(INPUT_NAME, &io_shape)],
            output: vec![value_info(OUTPUT_NAME, &io_shape)],
            ..Default::default()
        }),
        ..Default::default()
    };
    Ok((model, summary))
}

/// The serialised ONNX file of `net` for `n`×`n` frames, and its summary.
pub fn onnx_bytes(net: &UNet, config: &UNetConfig, n: usize) -> Result<(Vec<u8>, OnnxSummary), PerceptionError> {
    let (model, summary) = to_onnx(net, config, n)?;
    Ok((model.encode_to_vec(), summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{Engine, EngineKind};
    use crate::segment::{PostSettings, Segmenter};
    use burn::tensor::Device;
    use tract_onnx::prelude::*;

    /// Runs an ONNX file with tract-onnx (its own loader, not our engine's graph).
    fn run_onnx(bytes: &[u8], input: &[f32], n: usize) -> Vec<f32> {
        let model = tract_onnx::onnx().model_for_read(&mut &bytes[..]).unwrap().into_optimized().unwrap();
        let plan = model.into_runnable().unwrap();
        let x = tract_ndarray::Array4::from_shape_vec((1, 1, n, n), input.to_vec()).unwrap();
        let out = plan.run(tvec!(Tensor::from(x).into_tvalue())).unwrap();
        out[0].to_plain_array_view::<f32>().unwrap().iter().copied().collect()
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// The shipped model, exported and read back by tract-onnx, gives the engine's logits.
    #[test]
    fn shipped_model_round_trips_through_onnx() {
        let seg = Segmenter::builtin(PostSettings::default()).unwrap();
        let (config, n) = (seg.info().unet, seg.info().input_size);
        let (bytes, summary) = onnx_bytes(seg.net(), &config, n).unwrap();
        let decoded = pb::ModelProto::decode(&bytes[..]).unwrap();
        let graph = decoded.graph.unwrap();
        assert_eq!(graph.node.len(), summary.nodes);
        assert_eq!(graph.node.iter().filter(|n| n.op_type == "Conv").count(), 4 * config.depth + 2 + 1);
        assert_eq!(summary.inputs, vec![(INPUT_NAME.to_string(), vec![1, 1, n as i64, n as i64])]);
        // A deterministic frame-like input: speckle-like texture with a dark disc.
        let input: Vec<f32> = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f32, (i / n) as f32);
                let disc = ((x - 0.5 * n as f32).hypot(y - 0.55 * n as f32) < 0.08 * n as f32) as u8 as f32;
                (0.5 + 0.3 * ((i * 7919 % 1009) as f32 / 1009.0 - 0.5)) * (1.0 - 0.85 * disc)
            })
            .collect();
        let engine = Engine::new(EngineKind::Tract, seg.net(), n).unwrap().logits(&input, n).unwrap();
        let onnx = run_onnx(&bytes, &input, n);
        let diff = max_abs_diff(&engine, &onnx);
        assert!(diff <= 1e-4, "max |engine − ONNX| = {diff}");
        assert!(engine.iter().any(|&z| z > 0.0) && engine.iter().any(|&z| z < 0.0), "a trivial output proves nothing");
    }

    /// Every architecture shape round-trips, including the plain U-Net (no stem).
    #[test]
    fn small_networks_round_trip_and_bad_sides_are_refused() {
        let device = Device::flex();
        for config in [
            UNetConfig { base_channels: 4, depth: 2, stem_factor: 4 },
            UNetConfig { base_channels: 3, depth: 1, stem_factor: 1 },
        ] {
            let net = UNet::seeded(config, &device, 5);
            let n = 32;
            let input: Vec<f32> = (0..n * n).map(|i| ((i * 37 % 101) as f32) / 100.0).collect();
            let (bytes, _) = onnx_bytes(&net, &config, n).unwrap();
            let burn = Engine::new(EngineKind::Burn, &net, n).unwrap().logits(&input, n).unwrap();
            let diff = max_abs_diff(&burn, &run_onnx(&bytes, &input, n));
            assert!(diff <= 1e-4, "{config:?}: max |burn − ONNX| = {diff}");
        }
        let config = UNetConfig { base_channels: 4, depth: 2, stem_factor: 4 };
        let net = UNet::new(config, &device);
        let err = to_onnx(&net, &config, 24).unwrap_err().to_string();
        assert!(err.contains("24") && err.contains("16"), "{err}");
    }
}
