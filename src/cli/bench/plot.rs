//! `neat-rt bench`: the wake-up latency histogram PNG.

#[allow(unused_imports)]
use super::*;

/// Counts per bin of `bins` equal bins over `[0, max]` (values above go to the last).
pub(super) fn histogram(v: &[f64], max: f64, bins: usize) -> Vec<u32> {
    let bw = max / bins as f64;
    let mut counts = vec![0u32; bins];
    for x in v {
        let i = if bw > 0.0 { (x / bw) as usize } else { 0 };
        counts[i.min(bins - 1)] += 1;
    }
    counts
}

/// Wake-up latency histogram, log-scale counts so that the tail is visible.
pub(super) fn latency_png(lat_us: &[f64], cl: &ControlLoop, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    const W: u32 = 1000;
    const H: u32 = 600;
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("plotting {}: {e:?}", path.display());
    let text = crate::cli::report::register_font();
    let max = lat_us.iter().copied().fold(1.0, f64::max);
    let bins = 100usize;
    let bw = max / bins as f64;
    let counts = histogram(lat_us, max, bins);
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut b = ChartBuilder::on(&root);
        b.margin(20);
        if text {
            let caption = format!(
                "control wake-up latency: {} periods of {} us, load {:?}, max {:.1} us",
                cl.periods, cl.period_us, cl.load.kind, cl.wakeup_us.max
            );
            b.caption(caption, ("sans-serif", 20))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(0.0..max * 1.02, (0.5f64..top as f64 * 2.0).log_scale())
            .map_err(|e| err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc("wake-up latency (us)")
                .y_desc("periods (log)")
                .draw()
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c > 0)
                    .map(|(i, &c)| {
                        let x0 = i as f64 * bw;
                        Rectangle::new([(x0, 0.5), (x0 + bw, c as f64)], BLUE.filled())
                    }),
            )
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let img = image::RgbImage::from_raw(W, H, buf).context("plot buffer size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    neat_models::manifest::write_atomic(path, &png)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
