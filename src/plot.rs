//! The one drawing module of `neat-rt`: the charts of `report` and `bench`
//! (histograms, time traces) and the marks of the demo's strips, all drawn
//! with plotters into RGB buffers and written as PNG.
//!
//! Text needs a TrueType font; plotters' `ab_glyph` backend gets the system's
//! DejaVu Sans (Debian `fonts-dejavu-core`) if present, else plots are drawn
//! without labels and a warning says so.

use anyhow::Context;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Width of a chart, px.
pub const CHART_WIDTH_PX: u32 = 1000;
/// Height of a chart, px.
pub const CHART_HEIGHT_PX: u32 = 600;
/// Size of a chart's title, px.
const CAPTION_PX: u32 = 22;

/// Registers the system's DejaVu Sans for plotters' text; false when none is found.
pub fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                // The font must live for the process: leaked once.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        tracing::warn!(
            "no TrueType font found ({}); plots are drawn without labels",
            FONT_PATHS.join(", ")
        );
        false
    })
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plotting: {e:?}")
}

/// Writes `rgb` (`width_px` x `height_px` RGB24) to `path` as PNG, atomically.
pub fn write_png(path: &Path, width_px: u32, height_px: u32, rgb: Vec<u8>) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(width_px, height_px, rgb).context("plot buffer size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    neat_models::manifest::write_atomic(path, &png)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

type Chart<'a, 'b, Y> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, Y>>;

/// Title and axis names of a chart.
struct Axes<'a> {
    title: &'a str,
    x_desc: &'a str,
    y_desc: Option<&'a str>,
    /// A legend of the labelled series.
    legend: bool,
}

/// A white chart over `x` and `y`, titled and labelled when a font is
/// there, its series drawn by `draw(chart, text)` (with a legend of those
/// it labels when `axes.legend`), written to `path`.
fn chart_png<Y>(
    path: &Path,
    axes: &Axes<'_>,
    x: Range<f64>,
    y: Y,
    draw: impl FnOnce(&mut Chart<'_, '_, Y::CoordDescType>, bool) -> anyhow::Result<()>,
) -> anyhow::Result<()>
where
    Y: AsRangedCoord,
    Y::CoordDescType: ValueFormatter<<Y::CoordDescType as Ranged>::ValueType>,
{
    let text = register_font();
    let (w, h) = (CHART_WIDTH_PX, CHART_HEIGHT_PX);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut b = ChartBuilder::on(&root);
        b.margin(20);
        if text {
            b.caption(axes.title, ("sans-serif", CAPTION_PX))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b.build_cartesian_2d(x, y).map_err(plot_err)?;
        if text {
            let mut mesh = chart.configure_mesh();
            mesh.x_desc(axes.x_desc);
            if let Some(y_desc) = axes.y_desc {
                mesh.y_desc(y_desc);
            }
            mesh.draw().map_err(plot_err)?;
        }
        draw(&mut chart, text)?;
        if text && axes.legend {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    write_png(path, w, h, buf)
}

/// Counts per bin of `bins` equal bins over `[0, max]` (values above go to
/// the last, negative ones to the first); `bins` at least 1.
pub fn histogram(v: &[f64], max: f64, bins: usize) -> Vec<u32> {
    let bins = bins.max(1);
    let bw = max / bins as f64;
    let mut counts = vec![0u32; bins];
    for x in v {
        let i = if bw > 0.0 { (x / bw) as usize } else { 0 };
        counts[i.min(bins - 1)] += 1;
    }
    counts
}

/// How a histogram chart looks.
pub struct Histogram<'a> {
    /// Title.
    pub title: &'a str,
    /// Name of the values' axis (with its unit).
    pub x_desc: &'a str,
    /// Name of the counts' axis.
    pub y_desc: &'a str,
    /// Equal bins from 0 to the largest value (at least 1).
    pub bins: usize,
    /// Counts on a log scale, so that a tail of single counts is visible.
    pub log_counts: bool,
}

/// Draws the histogram of `values` (non-negative) as `spec` says to `path` (PNG).
pub fn histogram_png(spec: &Histogram<'_>, values: &[f64], path: &Path) -> anyhow::Result<()> {
    let max = values.iter().copied().fold(1.0, f64::max);
    let counts = histogram(values, max, spec.bins);
    let bw = max / counts.len() as f64;
    let top = f64::from(counts.iter().copied().max().unwrap_or(1).max(1));
    let axes = Axes {
        title: spec.title,
        x_desc: spec.x_desc,
        y_desc: Some(spec.y_desc),
        legend: false,
    };
    let x = 0.0..max * 1.02;
    if spec.log_counts {
        let y = (0.5..top * 2.0).log_scale();
        chart_png(path, &axes, x, y, |c, _| bars(c, &counts, bw, 0.5))
    } else {
        let y = 0.0..top * 1.1 + 1.0;
        chart_png(path, &axes, x, y, |c, _| bars(c, &counts, bw, 0.0))
    }
}

/// One bar per non-empty bin of width `bw`, from `floor` up to its count.
fn bars<Y: Ranged<ValueType = f64>>(
    chart: &mut Chart<'_, '_, Y>,
    counts: &[u32],
    bw: f64,
    floor: f64,
) -> anyhow::Result<()> {
    let bars = counts
        .iter()
        .enumerate()
        .filter(|(_, &c)| c > 0)
        .map(|(i, &c)| {
            let x0 = i as f64 * bw;
            Rectangle::new([(x0, floor), (x0 + bw, f64::from(c))], BLUE.filled())
        });
    chart.draw_series(bars).map_err(plot_err)?;
    Ok(())
}

/// One time trace: its name, colour and values (one per time; non-finite
/// values are left out).
pub struct Trace<'a> {
    /// Name in the legend.
    pub name: &'a str,
    /// Line colour.
    pub rgb: [u8; 3],
    /// Values.
    pub values: Vec<f64>,
}

/// Time traces of `series` against time `t_s` (seconds), titled `title`, to `path` (PNG).
pub fn traces_png(
    title: &str,
    t_s: &[f64],
    series: &[Trace<'_>],
    path: &Path,
) -> anyhow::Result<()> {
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for x in series
        .iter()
        .flat_map(|s| s.values.iter())
        .filter(|x| x.is_finite())
    {
        lo = lo.min(*x);
        hi = hi.max(*x);
    }
    if lo > hi {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(0.05);
    let t1 = t_s.last().copied().unwrap_or(1.0).max(1e-3);
    let t0 = t_s.first().copied().unwrap_or(0.0).min(t1 - 1e-3);
    let axes = Axes {
        title,
        x_desc: "time (s)",
        y_desc: None,
        legend: true,
    };
    chart_png(
        path,
        &axes,
        t0..t1,
        (lo - pad)..(hi + pad),
        |chart, text| {
            for s in series {
                let [r, g, b] = s.rgb;
                let colour = RGBColor(r, g, b);
                let pts = t_s
                    .iter()
                    .zip(&s.values)
                    .filter(|(_, y)| y.is_finite())
                    .map(|(x, y)| (*x, *y));
                let drawn = chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                    .map_err(plot_err)?;
                if text {
                    let c = colour;
                    drawn
                        .label(s.name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
                }
            }
            Ok(())
        },
    )
}

/// Marks drawn over one rectangle of a picture: a filled square at its top
/// left with a label beside it, and a polyline with a dot at each point.
pub struct Marks<'a> {
    /// Top left corner of the rectangle in the picture, px.
    pub origin_px: (u32, u32),
    /// Size of the rectangle, px.
    pub size_px: (u32, u32),
    /// Colour of the square.
    pub square_rgb: [u8; 3],
    /// Label beside the square (drawn only when a font is there).
    pub label: &'a str,
    /// Points of the polyline, px in the rectangle.
    pub path_px: &'a [(i32, i32)],
    /// Colour of the polyline and its dots.
    pub path_rgb: [u8; 3],
}

/// Draws `marks` into `rgb` (`size_px` RGB24).
pub fn draw_marks(rgb: &mut [u8], size_px: (u32, u32), marks: &Marks<'_>) -> anyhow::Result<()> {
    let err = |e| anyhow::anyhow!("drawing marks: {e:?}");
    let root = BitMapBackend::with_buffer(rgb, size_px).into_drawing_area();
    let area = root.clone().shrink(marks.origin_px, marks.size_px);
    let [r, g, b] = marks.square_rgb;
    area.draw(&Rectangle::new(
        [(6, 6), (30, 30)],
        RGBColor(r, g, b).filled(),
    ))
    .map_err(err)?;
    if !marks.path_px.is_empty() {
        let [r, g, b] = marks.path_rgb;
        let colour = RGBColor(r, g, b);
        area.draw(&PathElement::new(
            marks.path_px.to_vec(),
            colour.stroke_width(2),
        ))
        .map_err(err)?;
        for &p in marks.path_px {
            area.draw(&Circle::new(p, 4, colour.filled()))
                .map_err(err)?;
        }
    }
    if register_font() {
        let style = ("sans-serif", 15).into_font().color(&WHITE);
        area.draw(&Text::new(marks.label.to_string(), (38, 12), style))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_bins_cover_the_range() {
        let c = histogram(&[0.0, 0.5, 1.0, 9.99, 10.0, 50.0], 10.0, 10);
        assert_eq!(c.iter().sum::<u32>(), 6);
        assert_eq!(c[0], 2);
        assert_eq!(c[9], 3);
        assert_eq!(histogram(&[3.0], 0.0, 0), [1]);
    }

    #[test]
    fn charts_are_pngs_of_the_chart_size() {
        let dir = tempfile::tempdir().unwrap();
        let values: Vec<f64> = (0..500).map(|k| f64::from(k % 37) * 1.5).collect();
        for log_counts in [false, true] {
            let p = dir.path().join(format!("h-{log_counts}.png"));
            let spec = Histogram {
                title: "t",
                x_desc: "x",
                y_desc: "y",
                bins: 50,
                log_counts,
            };
            histogram_png(&spec, &values, &p).unwrap();
            let img = image::open(&p).unwrap();
            assert_eq!(
                (img.width(), img.height()),
                (CHART_WIDTH_PX, CHART_HEIGHT_PX)
            );
        }
        let p = dir.path().join("t.png");
        let t: Vec<f64> = (0..100).map(|k| f64::from(k) * 0.05).collect();
        let trace = Trace {
            name: "v",
            rgb: [255, 0, 0],
            values: t.iter().map(|x| x.sin()).collect(),
        };
        traces_png("t", &t, &[trace], &p).unwrap();
        assert_eq!(image::open(&p).unwrap().width(), CHART_WIDTH_PX);
    }
}
