//! Decoding of field outputs into waypoints (official `plan`) and the red-light count.
//!
//! Output layouts follow [`crate::contract`]: occupancy logits `[K][Q]`, offsets
//! `[2][Q]` (BEV pixels), both for one batch element, row-major.

use crate::bev::{bev_px_to_ego_m, BevPointPx};
use crate::grid::Query;
use crate::NeatConfig;

/// The waypoint bound and the fixed-capacity waypoint storage are the
/// control law's ([`neat_control::MAX_PRED_LEN`]): every decoded plan fits
/// its input.
pub use neat_control::{Waypoints, MAX_PRED_LEN};
/// Upper bound on time steps of the plan grid.
pub const MAX_TOT_LEN: usize = MAX_PRED_LEN + 4;

/// Errors from decoding network outputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The named output holds NaN or an infinity.
    #[error("network output `{output}` holds a non-finite value at index {index}")]
    NonFinite {
        /// Output tensor name.
        output: &'static str,
        /// First offending flat index.
        index: usize,
    },
    /// An output's length does not match the query count.
    #[error("network output `{output}` has {found} values, expected {expected}")]
    Length {
        /// Output tensor name.
        output: &'static str,
        /// Expected number of values.
        expected: usize,
        /// Number found.
        found: usize,
    },
}

fn check(output: &'static str, data: &[f32], expected: usize) -> Result<(), DecodeError> {
    if data.len() != expected {
        return Err(DecodeError::Length {
            output,
            expected,
            found: data.len(),
        });
    }
    match data.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(DecodeError::NonFinite { output, index }),
        None => Ok(()),
    }
}

/// Adds predicted offsets to the plan-grid queries in place (official
/// `plan_grid[:, :, :2] += off.transpose(1, 2)`). `offsets` is the `[2][Q]`
/// output for all `q_total` queries, of which the plan grid is the first
/// `plan.len()`.
pub fn apply_plan_offsets(
    plan: &mut [Query],
    offsets: &[f32],
    q_total: usize,
) -> Result<(), DecodeError> {
    check("offsets", offsets, 2 * q_total)?;
    for (i, q) in plan.iter_mut().enumerate() {
        q[0] += offsets[i];
        q[1] += offsets[q_total + i];
    }
    Ok(())
}

/// Mean position per time step of the (refined) plan grid, in metres: the
/// official `plan` output for all `seq_len + pred_len` steps.
pub fn plan_means_m(plan: &[Query], cfg: &NeatConfig) -> heapless::Vec<[f32; 2], MAX_TOT_LEN> {
    let tot = cfg.tot_len();
    let points = plan.len() / tot;
    let mut out = heapless::Vec::new();
    for t in 0..tot {
        let (mut sx, mut sy) = (0.0f32, 0.0f32);
        for p in 0..points {
            let q = plan[p * tot + t];
            sx += q[0];
            sy += q[1];
        }
        let mean = BevPointPx::new(sx / points as f32, sy / points as f32);
        let m = bev_px_to_ego_m(mean, cfg);
        // Capacity is guaranteed by NeatConfig::validate (tot_len <= MAX_TOT_LEN).
        let _ = out.push([m.x, m.y]);
    }
    out
}

/// The future waypoints the controller uses: plan means for `t >= seq_len`.
pub fn waypoints_m(plan: &[Query], cfg: &NeatConfig) -> Waypoints {
    plan_means_m(plan, cfg)
        .iter()
        .skip(cfg.seq_len)
        .copied()
        .collect()
}

/// Number of queries in `range` whose argmax class (first maximum, as
/// `torch.argmax`) is `red_class`. `occupancy` is the `[K][Q]` logits output.
pub fn red_light_count(
    occupancy: &[f32],
    num_class: usize,
    q_total: usize,
    range: std::ops::Range<usize>,
    red_class: usize,
) -> Result<usize, DecodeError> {
    check("occupancy", occupancy, num_class * q_total)?;
    let mut count = 0;
    for q in range {
        let mut best = 0;
        for k in 1..num_class {
            if occupancy[k * q_total + q] > occupancy[best * q_total + q] {
                best = k;
            }
        }
        count += (best == red_class) as usize;
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::plan_grid;

    #[test]
    fn plan_decoding_matches_official_arithmetic() {
        let cfg = NeatConfig::default();
        let mut plan = plan_grid(&cfg);
        let q_total = 7;
        let mut off = vec![0.0f32; 2 * q_total];
        for t in 0..5 {
            off[t] = 12.8 + t as f32; // x back to the centre, then t px right
            off[q_total + t] = -(t as f32) * 11.0; // 2 m forward per step
        }
        apply_plan_offsets(&mut plan, &off, q_total).unwrap();
        let wps = waypoints_m(&plan, &cfg);
        assert_eq!(wps.len(), 4);
        for (i, w) in wps.iter().enumerate() {
            let t = (i + 1) as f32;
            assert!((w[0] - t / 5.5).abs() < 1e-5, "{w:?}");
            assert!((w[1] + 2.0 * t).abs() < 1e-4, "{w:?}");
        }
    }

    #[test]
    fn red_light_argmax_first_maximum() {
        // K=5, Q=3: query 0 red, query 1 tie between 1 and 3 (first wins), query 2 red.
        let q = 3;
        let mut occ = vec![0.0f32; 5 * q];
        occ[3 * q] = 1.0;
        occ[q + 1] = 2.0;
        occ[3 * q + 1] = 2.0;
        occ[3 * q + 2] = 0.5;
        assert_eq!(red_light_count(&occ, 5, q, 0..3, 3).unwrap(), 2);
        assert_eq!(red_light_count(&occ, 5, q, 1..3, 3).unwrap(), 1);
    }

    #[test]
    fn non_finite_outputs_are_refused() {
        let mut occ = vec![0.0f32; 10];
        occ[4] = f32::NAN;
        let e = red_light_count(&occ, 5, 2, 0..2, 3).unwrap_err();
        assert_eq!(
            e,
            DecodeError::NonFinite {
                output: "occupancy",
                index: 4
            }
        );
        let mut plan = plan_grid(&NeatConfig::default());
        let e = apply_plan_offsets(&mut plan, &[0.0; 3], 5).unwrap_err();
        assert!(matches!(
            e,
            DecodeError::Length {
                output: "offsets",
                ..
            }
        ));
    }
}
