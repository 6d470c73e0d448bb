//! Inference engines for the trained [`UNet`], with the same weights: burn's `flex` backend
//! (what trains it) and tract (pure-Rust inference, built here as a tract graph from the burn
//! module's tensors — no ONNX file, no Python). `aorta bench perception` measures both; the
//! service takes the one its `engine` setting names.

use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};
use tract_core::internal::*;
use tract_core::ops::array::{MultiBroadcastTo, TypedConcat};
use tract_core::ops::cnn::{Conv, KernelFormat, MaxPool, PaddingSpec, PoolSpec};
use tract_core::ops::nn::DataFormat;

use crate::error::PerceptionError;
use crate::model::{ConvBlock, UNet};

/// Which engine runs the network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EngineKind {
    /// burn `flex` (multi-threaded with rayon).
    Burn,
    /// tract (optimised plan, single-threaded).
    #[default]
    Tract,
}

/// A network ready to run on one `n`×`n` frame at a time.
pub enum Engine {
    /// burn module on the `flex` device.
    Burn(Box<UNet>, Device),
    /// tract plan.
    Tract(Arc<TypedSimplePlan>),
}

fn engine_err(e: impl std::fmt::Display) -> PerceptionError {
    PerceptionError::Frame(format!("inference engine: {e}"))
}

impl Engine {
    /// Prepares `net` for `kind` at input side `n`.
    pub fn new(kind: EngineKind, net: &UNet, n: usize) -> Result<Engine, PerceptionError> {
        Ok(match kind {
            EngineKind::Burn => Engine::Burn(Box::new(net.clone()), Device::flex()),
            EngineKind::Tract => Engine::Tract(tract_plan(net, n).map_err(|e| engine_err(format!("{e:?}")))?),
        })
    }

    /// Logits for one frame of intensities in [0, 1] (`n`·`n` values, row-major).
    pub fn logits(&self, input: &[f32], n: usize) -> Result<Vec<f32>, PerceptionError> {
        match self {
            Engine::Burn(net, device) => {
                let x = Tensor::<4>::from_data(TensorData::new(input.to_vec(), [1, 1, n, n]), device);
                net.forward(x).into_data().try_to_vec::<f32>().map_err(|e| engine_err(format!("{e:?}")))
            }
            Engine::Tract(plan) => {
                let x = tract_ndarray::Array4::from_shape_vec((1, 1, n, n), input.to_vec()).map_err(engine_err)?;
                let out = plan.run(tvec!(Tensor4::from(x).into_tvalue())).map_err(|e| engine_err(format!("{e:?}")))?;
                let view = out[0].to_plain_array_view::<f32>().map_err(|e| engine_err(format!("{e:?}")))?;
                Ok(view.iter().copied().collect())
            }
        }
    }
}

type Tensor4 = tract_core::prelude::Tensor;

fn dims(v: &[usize]) -> TVec<TDim> {
    v.iter().map(|&d| d.to_dim()).collect()
}

/// Weights `[out, in, k, k]` and bias `[out]` of a burn convolution, as tract constants.
fn conv_weights(conv: &Conv2d) -> TractResult<(Tensor4, Tensor4, usize, usize, usize)> {
    let w = conv.weight.val();
    let [o, i, kh, kw] = w.dims();
    let data = w.into_data().try_to_vec::<f32>().map_err(|e| format_err!("{e:?}"))?;
    let kernel = Tensor4::from_shape(&[o, i, kh, kw], &data)?;
    let bias = match &conv.bias {
        Some(b) => {
            let v = b.val().into_data().try_to_vec::<f32>().map_err(|e| format_err!("{e:?}"))?;
            Tensor4::from_shape(&[o], &v)?
        }
        None => Tensor4::from_shape(&[o], &vec![0f32; o])?,
    };
    Ok((kernel, bias, i, o, kh))
}

/// Builds the tract graph of [`UNet::forward`] (standardisation included) and optimises it.
fn tract_plan(net: &UNet, n: usize) -> TractResult<Arc<TypedSimplePlan>> {
    let f = net.stem_factor;
    let mut m = TypedModel::default();
    let x = m.add_source("frame", f32::fact([1, 1, n, n]))?;
    let shift = m.add_const("shift", Tensor4::from_shape(&[1, 1, 1, 1], &[0.35f32])?)?;
    let gain = m.add_const("gain", Tensor4::from_shape(&[1, 1, 1, 1], &[4.0f32])?)?;
    let zero = m.add_const("zero", Tensor4::from_shape(&[1, 1, 1, 1], &[0.0f32])?)?;
    let x = m.wire_node("centre", tract_core::ops::math::sub(), &[x, shift])?[0];
    let mut x = m.wire_node("scale", tract_core::ops::math::mul(), &[x, gain])?[0];
    let h = n / f;
    if f > 1 {
        // [1,1,N,N] → [1,1,h,f,h,f] → [1,1,f,f,h,h] → [1,f²,h,h] (as `space_to_depth`).
        x = m.wire_node("s2d.split_rows", AxisOp::Reshape(2, dims(&[n]), dims(&[h, f])), &[x])?[0];
        x = m.wire_node("s2d.split_cols", AxisOp::Reshape(4, dims(&[n]), dims(&[h, f])), &[x])?[0];
        x = m.wire_node("s2d.move_dy", AxisOp::Move(3, 2), &[x])?[0];
        x = m.wire_node("s2d.move_dx", AxisOp::Move(5, 3), &[x])?[0];
        x = m.wire_node("s2d.merge", AxisOp::Reshape(1, dims(&[1, f, f]), dims(&[f * f])), &[x])?[0];
    }
    let mut conv_id = 0;
    let mut conv = |m: &mut TypedModel, x: OutletId, c: &Conv2d, relu: bool| -> TractResult<OutletId> {
        conv_id += 1;
        let (kernel, bias, i, o, k) = conv_weights(c)?;
        let name = format!("conv{conv_id}");
        let kernel = m.add_const(format!("{name}.kernel"), kernel)?;
        let bias = m.add_const(format!("{name}.bias"), bias)?;
        let op = Conv {
            pool_spec: PoolSpec {
                data_format: DataFormat::NCHW,
                kernel_shape: tvec![k, k],
                padding: if k == 1 { PaddingSpec::Valid } else { PaddingSpec::SameUpper },
                dilations: None,
                strides: None,
                input_channels: i,
                output_channels: o,
            },
            kernel_fmt: KernelFormat::OIHW,
            group: 1,
            q_params: None,
        };
        let y = m.wire_node(&name, op, &[x, kernel, bias])?[0];
        if relu { Ok(m.wire_node(format!("{name}.relu"), tract_core::ops::math::max(), &[y, zero])?[0]) } else { Ok(y) }
    };
    let mut block = |m: &mut TypedModel, x: OutletId, b: &ConvBlock| -> TractResult<OutletId> {
        let y = conv(m, x, &b.conv1, true)?;
        conv(m, y, &b.conv2, true)
    };
    let mut skips = Vec::new();
    let mut side = h;
    for (l, b) in net.encoder.iter().enumerate() {
        let y = block(&mut m, x, b)?;
        skips.push((y, side));
        let channels = m.outlet_fact(y)?.shape[1].to_usize()?;
        let pool = MaxPool {
            pool_spec: PoolSpec {
                data_format: DataFormat::NCHW,
                kernel_shape: tvec![2, 2],
                padding: PaddingSpec::Valid,
                dilations: None,
                strides: Some(tvec![2, 2]),
                input_channels: channels,
                output_channels: channels,
            },
            with_index_outputs: None,
        };
        x = m.wire_node(format!("pool{l}"), pool, &[y])?[0];
        side /= 2;
    }
    x = block(&mut m, x, &net.bottleneck)?;
    for (l, b) in net.decoder.iter().enumerate() {
        let (skip, skip_side) = skips.pop().ok_or_else(|| format_err!("decoder deeper than encoder"))?;
        let channels = m.outlet_fact(x)?.shape[1].to_usize()?;
        // Nearest ×2: [1,C,s,s] → [1,C,s,1,s,1] → broadcast [1,C,s,2,s,2] → [1,C,2s,2s].
        let up = format!("up{l}");
        let mut u = m.wire_node(format!("{up}.a"), AxisOp::Add(3), &[x])?[0];
        u = m.wire_node(format!("{up}.b"), AxisOp::Add(5), &[u])?[0];
        let shape = ShapeFact::from_dims([1, channels, side, 2, side, 2]);
        u = m.wire_node(format!("{up}.broadcast"), MultiBroadcastTo { shape }, &[u])?[0];
        u = m.wire_node(
            format!("{up}.merge"),
            AxisOp::Reshape(2, dims(&[side, 2, side, 2]), dims(&[skip_side, skip_side])),
            &[u],
        )?[0];
        side = skip_side;
        let cat = m.wire_node(format!("cat{l}"), TypedConcat { axis: 1 }, &[u, skip])?[0];
        x = block(&mut m, cat, b)?;
    }
    x = conv(&mut m, x, &net.head, false)?;
    if f > 1 {
        // [1,f²,h,h] → [1,1,f,f,h,h] → [1,1,h,f,h,f] → [1,1,N,N] (as `depth_to_space`).
        x = m.wire_node("d2s.split", AxisOp::Reshape(1, dims(&[f * f]), dims(&[1, f, f])), &[x])?[0];
        x = m.wire_node("d2s.move_rows", AxisOp::Move(4, 2), &[x])?[0];
        x = m.wire_node("d2s.move_cols", AxisOp::Move(5, 4), &[x])?[0];
        x = m.wire_node("d2s.merge", AxisOp::Reshape(2, dims(&[h, f, h, f]), dims(&[n, n])), &[x])?[0];
    }
    m.select_output_outlets(&[x])?;
    TypedSimplePlan::new(m.into_optimized()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::UNetConfig;

    #[test]
    fn tract_and_burn_agree_on_the_same_weights() {
        let device = Device::flex();
        for config in [
            UNetConfig { base_channels: 4, depth: 2, stem_factor: 4 },
            UNetConfig { base_channels: 3, depth: 1, stem_factor: 1 },
        ] {
            let net = UNet::seeded(config, &device, 3);
            let n = 32;
            let input: Vec<f32> = (0..n * n).map(|i| ((i * 37 % 101) as f32) / 100.0).collect();
            let burn = Engine::new(EngineKind::Burn, &net, n).unwrap().logits(&input, n).unwrap();
            let tract = Engine::new(EngineKind::Tract, &net, n).unwrap().logits(&input, n).unwrap();
            assert_eq!(burn.len(), tract.len());
            let max_diff = burn.iter().zip(&tract).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            let scale = burn.iter().map(|v| v.abs()).fold(1e-6f32, f32::max);
            assert!(max_diff <= 1e-4 * scale.max(1.0), "{config:?}: max |burn − tract| = {max_diff} (scale {scale})");
        }
    }
}
