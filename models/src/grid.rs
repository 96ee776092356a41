//! The official NEAT test-time query grids (`create_plan_grid`, `create_light_grid`).
//!
//! Queries are `(x_px, y_px, t)` in BEV pixels (see [`crate::bev`]), laid out in
//! `meshgrid(x, y, t)` "ij" order: index `(ix * ny + iy) * nt + it`.

use crate::NeatConfig;

/// One field query: `[x_px, y_px, t]`.
pub type Query = [f32; 3];

/// `torch.linspace(start, end, steps)` in float32, with the same evaluation order
/// (first half counted up from `start`, second half down from `end`) so the grid
/// is bit-identical to the official one; `steps == 1` yields `[start]`.
pub fn linspace(start: f32, end: f32, steps: usize) -> Vec<f32> {
    match steps {
        0 => Vec::new(),
        1 => vec![start],
        _ => {
            let step = (end - start) / (steps - 1) as f32;
            let halfway = steps / 2;
            (0..steps)
                .map(|i| {
                    if i < halfway {
                        start + step * i as f32
                    } else {
                        end - step * (steps - i - 1) as f32
                    }
                })
                .collect()
        }
    }
}

fn meshgrid(xs: &[f32], ys: &[f32], ts: &[f32]) -> Vec<Query> {
    let mut out = Vec::with_capacity(xs.len() * ys.len() * ts.len());
    for &x in xs {
        for &y in ys {
            for &t in ts {
                out.push([x, y, t]);
            }
        }
    }
    out
}

/// The plan grid: `plan_points^2` points around the ego origin, repeated for each
/// of the `seq_len + pred_len` time steps. Its offsets locate the waypoints.
pub fn plan_grid(cfg: &NeatConfig) -> Vec<Query> {
    let half = cfg.plan_scale * cfg.axis_px / 2.0;
    let xs = linspace(-half, half, cfg.plan_points);
    let ys: Vec<f32> = linspace(0.0, cfg.plan_scale * cfg.axis_px, cfg.plan_points)
        .into_iter()
        .map(|v| cfg.offset_px - v)
        .collect();
    let t_last = (cfg.tot_len() - 1) as f32;
    let ts = linspace(0.0, t_last, cfg.tot_len());
    meshgrid(&xs, &ys, &ts)
}

/// The light grid: `light_x_steps x light_y_steps` points to the right of and in
/// front of the vehicle at `t = 0`; a red light is any of them classified red.
pub fn light_grid(cfg: &NeatConfig) -> Vec<Query> {
    let xs = linspace(0.0, cfg.axis_px / 2.0, cfg.light_x_steps);
    let ys: Vec<f32> = linspace(0.0, cfg.axis_px, cfg.light_y_steps)
        .into_iter()
        .map(|v| cfg.offset_px - v)
        .collect();
    let ts = linspace(0.0, 1.0, 1);
    meshgrid(&xs, &ys, &ts)
}

/// The query set the runtime sends to the field in one call: the plan grid
/// followed by the light grid.
#[derive(Debug, Clone, PartialEq)]
pub struct QuerySet {
    /// All queries, plan grid first.
    pub queries: Vec<Query>,
    /// Number of leading plan-grid queries.
    pub plan_len: usize,
}

impl QuerySet {
    /// Builds the official plan + light query set for `cfg`.
    pub fn official(cfg: &NeatConfig) -> Self {
        let mut queries = plan_grid(cfg);
        let plan_len = queries.len();
        queries.extend(light_grid(cfg));
        Self { queries, plan_len }
    }

    /// Total queries.
    pub fn len(&self) -> usize {
        self.queries.len()
    }

    /// True when there are no queries.
    pub fn is_empty(&self) -> bool {
        self.queries.is_empty()
    }

    /// Index range of the light-grid queries.
    pub fn light_range(&self) -> std::ops::Range<usize> {
        self.plan_len..self.queries.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_matches_torch() {
        assert_eq!(linspace(3.0, 9.0, 1), vec![3.0]);
        assert_eq!(linspace(0.0, 4.0, 5), vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        let v = linspace(0.0, 256.0, 32);
        assert_eq!(v[0], 0.0);
        assert_eq!(v[31], 256.0);
        assert!((v[1] - 256.0 / 31.0).abs() < 1e-5);
    }

    #[test]
    fn official_grids() {
        let cfg = NeatConfig::default();
        let plan = plan_grid(&cfg);
        assert_eq!(plan.len(), 5);
        for (i, q) in plan.iter().enumerate() {
            assert_eq!(*q, [-12.8, 128.0, i as f32]);
        }
        let light = light_grid(&cfg);
        assert_eq!(light.len(), 512);
        assert_eq!(light[0], [0.0, 128.0, 0.0]);
        assert_eq!(light[31], [0.0, -128.0, 0.0]);
        assert_eq!(light[32][0], 128.0 / 15.0);
        assert_eq!(light[511], [128.0, -128.0, 0.0]);
        let set = QuerySet::official(&cfg);
        assert_eq!(set.len(), 517);
        assert_eq!(set.light_range(), 5..517);
    }

    #[test]
    fn plan_grid_with_several_points_is_meshgrid_ij() {
        let cfg = NeatConfig {
            plan_points: 2,
            ..NeatConfig::default()
        };
        let g = plan_grid(&cfg);
        assert_eq!(g.len(), 4 * 5);
        assert_eq!(g[0], [-12.8, 128.0, 0.0]);
        assert_eq!(g[5], [-12.8, 128.0 - 25.6, 0.0]);
        assert_eq!(g[10], [12.8, 128.0, 0.0]);
    }
}
