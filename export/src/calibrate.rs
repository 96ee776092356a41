//! Calibration of the int8 trunk: the f32 trunk head and tail graphs, built
//! with every trunk convolution's input as an extra output, run in tract on
//! the calibration crops; the range each input takes over the whole set
//! gives its uint8 scale and zero point ([`crate::quantize::ActivationQuant`]).

use crate::encoder::{build_trunk_part_with, TrunkForm, TrunkPart};
use crate::quantize::{
    ActivationQuant, ActivationRange, ActivationScales, CalibrationTaps, TrunkQuant,
};
use crate::weights::WeightSet;
use crate::{ConvForm, ExportError};
use neat_models::contract::ModelContract;
use neat_models::NeatConfig;
use std::collections::BTreeMap;
use tract_onnx::prelude::*;

fn tract_err(graph: &str) -> impl Fn(TractError) -> ExportError + '_ {
    move |e| ExportError::Tract {
        graph: graph.to_string(),
        message: format!("{e:#}"),
    }
}

/// One calibration graph: its plan and the conv prefix of each extra output
/// (output `i + 1` is the input of `convs[i]`).
struct TappedGraph {
    plan: std::sync::Arc<TypedSimplePlan>,
    convs: Vec<String>,
}

fn tapped(
    bytes: &[u8],
    graph: &str,
    taps: &CalibrationTaps,
    input: &[usize],
) -> Result<TappedGraph, ExportError> {
    let fail = tract_err(graph);
    let plan = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(&fail)?
        .with_input_fact(0, f32::fact(input).into())
        .map_err(&fail)?
        .into_optimized()
        .map_err(&fail)?
        .into_runnable()
        .map_err(&fail)?;
    let convs = taps.taps().into_iter().map(|(conv, _)| conv).collect();
    Ok(TappedGraph { plan, convs })
}

/// Runs `g` on `x`; folds each tapped input's range into `ranges`; returns the main output.
fn run_tapped(
    g: &TappedGraph,
    graph: &str,
    x: Tensor,
    ranges: &mut BTreeMap<String, ActivationRange>,
) -> Result<Tensor, ExportError> {
    let mut out = g.plan.run(tvec!(x.into())).map_err(tract_err(graph))?;
    if out.len() != g.convs.len() + 1 {
        return Err(ExportError::Tract {
            graph: graph.to_string(),
            message: format!("{} outputs, expected {}", out.len(), g.convs.len() + 1),
        });
    }
    for (conv, t) in g.convs.iter().zip(&out[1..]) {
        let v = t
            .try_as_plain_ram()
            .and_then(|v| v.as_slice::<f32>())
            .map_err(tract_err(graph))?;
        let Some(r) = ActivationRange::of(v) else {
            continue;
        };
        if !r.min.is_finite() || !r.max.is_finite() {
            return Err(ExportError::Unsupported(format!(
                "calibration: the input of `{conv}` is not finite on a calibration crop"
            )));
        }
        ranges
            .entry(conv.clone())
            .and_modify(|a| *a = a.union(r))
            .or_insert(r);
    }
    Ok(out.swap_remove(0).into_tensor())
}

/// The f32 direct trunk with every conv input recorded in `taps`.
fn calibration_form(taps: &CalibrationTaps) -> TrunkForm<'_> {
    TrunkForm {
        conv: ConvForm::Direct,
        quant: TrunkQuant::Calibrate(taps),
    }
}

/// The activation scales of every trunk convolution's input over
/// `crops` (each one camera crop `[3][crop][crop]`, raw 0..255 as the
/// encoder takes it).
pub fn calibrate_trunk(
    w: &WeightSet,
    cfg: &NeatConfig,
    crops: &[Vec<f32>],
) -> Result<ActivationScales, ExportError> {
    if crops.is_empty() {
        return Err(ExportError::Unsupported(
            "calibration: no calibration crops".into(),
        ));
    }
    let c = cfg.crop_px as usize;
    if let Some((i, bad)) = crops.iter().enumerate().find(|(_, x)| x.len() != 3 * c * c) {
        return Err(ExportError::Unsupported(format!(
            "calibration: crop {i} holds {} values, a {c}x{c} crop needs {}",
            bad.len(),
            3 * c * c
        )));
    }
    let head_taps = CalibrationTaps::new();
    let tail_taps = CalibrationTaps::new();
    let head = build_trunk_part_with(w, cfg, calibration_form(&head_taps), TrunkPart::Head)?;
    let tail = build_trunk_part_with(w, cfg, calibration_form(&tail_taps), TrunkPart::Tail)?;
    let split = ModelContract::for_config(cfg)
        .split_encoder
        .ok_or_else(|| ExportError::Unsupported("calibration: no split encoder contract".into()))?;
    let input = |g: &neat_models::contract::GraphContract| g.inputs[0].concrete_shape(1);
    let head = tapped(&head, "calibration head", &head_taps, &input(&split.head))?;
    let tail = tapped(&tail, "calibration tail", &tail_taps, &input(&split.tail))?;
    let mut ranges = BTreeMap::new();
    for crop in crops {
        let x = Tensor::from_shape(&[1, 3, c, c], crop).map_err(tract_err("calibration head"))?;
        let mid = run_tapped(&head, "calibration head", x, &mut ranges)?;
        run_tapped(&tail, "calibration tail", mid, &mut ranges)?;
    }
    ranges
        .into_iter()
        .map(|(conv, r)| ActivationQuant::from_range(r).map(|q| (conv, q)))
        .collect()
}
