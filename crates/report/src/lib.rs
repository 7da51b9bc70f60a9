//! Plots for vigil's reports, written as PNG files.
//!
//! - [`LinePlot`]: named series of `(x, y)` points, each optionally with a shaded band (e.g. 5-95 %),
//!   linear or logarithmic y axis — loss curves, cumulative detector scores over time, ROC curves.
//! - [`Histogram`]: bar charts of pre-binned counts, one or more groups side by side.
//! - [`BarChart`]: one bar per category with an error bar (e.g. a metric per detector, mean and std over seeds).
//!
//! Text is drawn with DejaVu Sans embedded in the binary (the `dejavu` crate), so plots look the same
//! on a machine without fonts. Drawing goes through `plotters`' bitmap backend.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// Drawing or writing the image failed.
    #[error("{path}: cannot draw the plot: {message}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// Nothing to plot.
    #[error("{path}: no finite data to plot")]
    Empty {
        /// The output file.
        path: PathBuf,
    },
}

/// The result type of this crate.
pub type Result<T, E = ReportError> = std::result::Result<T, E>;

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        // Registration only fails for unparsable bytes; the embedded font parses.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Series colours, in order: matplotlib's ten `tab10` colours (first six in the order plots with few
/// series always used), then black and dark gold, so that a plot of every built-in score (12) repeats
/// no colour.
const PALETTE: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 0),
    RGBColor(184, 134, 11),
];

/// One line of a [`LinePlot`].
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points, in x order.
    pub points: Vec<(f64, f64)>,
    /// Optional band: `(x, low, high)`.
    pub band: Vec<(f64, f64, f64)>,
}

/// A line plot.
#[derive(Debug, Clone, Default)]
pub struct LinePlot {
    /// Title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// The lines.
    pub series: Vec<Series>,
}

fn draw_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-12 {
        return Some((lo - 0.5, hi + 0.5));
    }
    Some((lo, hi))
}

impl LinePlot {
    /// Draws the plot into a `width x height` PNG at `path`.
    ///
    /// # Errors
    /// [`ReportError`] naming the file.
    pub fn write_png(&self, path: &Path, width: u32, height: u32) -> Result<(), ReportError> {
        register_font();
        let xs = self.series.iter().flat_map(|s| {
            s.points
                .iter()
                .map(|p| p.0)
                .chain(s.band.iter().map(|b| b.0))
        });
        let ys = self.series.iter().flat_map(|s| {
            s.points
                .iter()
                .map(|p| p.1)
                .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
        });
        let (x0, x1) = bounds(xs).ok_or_else(|| ReportError::Empty {
            path: path.to_path_buf(),
        })?;
        let ys: Vec<f64> = ys.filter(|v| !self.log_y || *v > 0.0).collect();
        let (y0, y1) = bounds(ys.into_iter()).ok_or_else(|| ReportError::Empty {
            path: path.to_path_buf(),
        })?;
        let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60);
        let pad = (y1 - y0) * 0.05;
        if self.log_y {
            let mut chart = builder
                .build_cartesian_2d(x0..x1, (y0 * 0.9..y1 * 1.1).log_scale())
                .map_err(|e| draw_err(path, e))?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(&self.y_label)
                .draw()
                .map_err(|e| draw_err(path, e))?;
            self.draw_series(&mut chart, path)?;
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        } else {
            let mut chart = builder
                .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
                .map_err(|e| draw_err(path, e))?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(&self.y_label)
                .draw()
                .map_err(|e| draw_err(path, e))?;
            self.draw_series(&mut chart, path)?;
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        }
        root.present().map_err(|e| draw_err(path, e))
    }

    fn draw_series<DB: DrawingBackend, CT>(
        &self,
        chart: &mut ChartContext<'_, DB, CT>,
        path: &Path,
    ) -> Result<(), ReportError>
    where
        CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
    {
        for (i, s) in self.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            if !s.band.is_empty() {
                let mut poly: Vec<(f64, f64)> = s.band.iter().map(|b| (b.0, b.2)).collect();
                poly.extend(s.band.iter().rev().map(|b| (b.0, b.1)));
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled())))
                    .map_err(|e| draw_err(path, e))?;
            }
            let points: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let drawn = chart
                .draw_series(LineSeries::new(points, color.stroke_width(2)))
                .map_err(|e| draw_err(path, e))?;
            if !s.label.is_empty() {
                drawn.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            }
        }
        Ok(())
    }
}

/// A histogram of pre-binned counts: `bin_edges` has one more entry than each group's counts.
#[derive(Debug, Clone, Default)]
pub struct Histogram {
    /// Title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Bin edges.
    pub bin_edges: Vec<f64>,
    /// `(label, counts)` per group, drawn as translucent overlapping bars.
    pub groups: Vec<(String, Vec<f64>)>,
}

impl Histogram {
    /// Bins `values` into `bins` equal bins over `[lo, hi]` (values outside are clamped to the ends).
    pub fn bin(values: &[f64], lo: f64, hi: f64, bins: usize) -> (Vec<f64>, Vec<f64>) {
        let bins = bins.max(1);
        let width = (hi - lo) / bins as f64;
        let edges = (0..=bins).map(|i| lo + width * i as f64).collect();
        let mut counts = vec![0.0; bins];
        for v in values.iter().filter(|v| v.is_finite()) {
            let i = (((v - lo) / width).floor().max(0.0) as usize).min(bins - 1);
            counts[i] += 1.0;
        }
        (edges, counts)
    }

    /// Draws the histogram into a PNG.
    ///
    /// # Errors
    /// [`ReportError`] naming the file.
    pub fn write_png(&self, path: &Path, width: u32, height: u32) -> Result<(), ReportError> {
        register_font();
        let (x0, x1) =
            bounds(self.bin_edges.iter().copied()).ok_or_else(|| ReportError::Empty {
                path: path.to_path_buf(),
            })?;
        let ymax = self
            .groups
            .iter()
            .flat_map(|g| g.1.iter().copied())
            .fold(0.0, f64::max);
        let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, 0.0..(ymax * 1.1).max(1.0))
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .draw()
            .map_err(|e| draw_err(path, e))?;
        for (gi, (label, counts)) in self.groups.iter().enumerate() {
            let color = PALETTE[gi % PALETTE.len()];
            let bars = counts.iter().enumerate().map(|(i, c)| {
                Rectangle::new(
                    [(self.bin_edges[i], 0.0), (self.bin_edges[i + 1], *c)],
                    color.mix(0.5).filled(),
                )
            });
            let drawn = chart.draw_series(bars).map_err(|e| draw_err(path, e))?;
            if !label.is_empty() {
                drawn.label(label.clone()).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.mix(0.5).filled())
                });
            }
        }
        if self.groups.iter().any(|g| !g.0.is_empty()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        }
        root.present().map_err(|e| draw_err(path, e))
    }
}

/// A horizontal bar chart: one bar per category (listed top to bottom), with an optional error bar
/// (e.g. mean and std over seeds).
#[derive(Debug, Clone, Default)]
pub struct BarChart {
    /// Title.
    pub title: String,
    /// Value-axis label.
    pub y_label: String,
    /// Value-axis range (`None`: from 0 to 10 % above the longest bar).
    pub y_range: Option<(f64, f64)>,
    /// `(category label, value, error half-width)`, drawn top to bottom.
    pub bars: Vec<(String, f64, f64)>,
    /// Colour index into the palette of each bar (same length as `bars`, or empty for one colour).
    pub colors: Vec<usize>,
}

impl BarChart {
    /// Draws the chart into a PNG, category labels left of the bars.
    ///
    /// # Errors
    /// [`ReportError`] naming the file.
    pub fn write_png(&self, path: &Path, width: u32, height: u32) -> Result<(), ReportError> {
        register_font();
        if self.bars.is_empty() {
            return Err(ReportError::Empty {
                path: path.to_path_buf(),
            });
        }
        let top = self
            .bars
            .iter()
            .map(|b| b.1 + b.2)
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        let (v0, v1) = self.y_range.unwrap_or((0.0, (top * 1.1).max(1e-9)));
        let n = self.bars.len();
        // Row i (from the top) sits at y = n - 1 - i.
        let labels: Vec<String> = self.bars.iter().rev().map(|b| b.0.clone()).collect();
        let longest = labels.iter().map(String::len).max().unwrap_or(0) as u32;
        let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(20 + 8 * longest)
            .build_cartesian_2d(v0..v1, -0.5..(n as f64 - 0.5))
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(2 * n + 1)
            .y_label_formatter(&|y: &f64| {
                let i = y.round();
                if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .x_desc(&self.y_label)
            .draw()
            .map_err(|e| draw_err(path, e))?;
        for (i, (_, value, err)) in self.bars.iter().enumerate() {
            let color = PALETTE[self.colors.get(i).copied().unwrap_or(0) % PALETTE.len()];
            let y = (n - 1 - i) as f64;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(v0, y - 0.35), (value.clamp(v0, v1), y + 0.35)],
                    color.mix(0.7).filled(),
                )))
                .map_err(|e| draw_err(path, e))?;
            if *err > 0.0 {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![((value - err).max(v0), y), ((value + err).min(v1), y)],
                        BLACK.stroke_width(2),
                    )))
                    .map_err(|e| draw_err(path, e))?;
            }
        }
        root.present().map_err(|e| draw_err(path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_score_gets_its_own_colour() {
        // A plot of all 12 built-in monitor scores (the cut-off sweep) must not repeat a colour.
        for (i, a) in PALETTE.iter().enumerate() {
            for b in &PALETTE[i + 1..] {
                assert_ne!((a.0, a.1, a.2), (b.0, b.1, b.2));
            }
        }
    }

    #[test]
    fn line_plots_and_histograms_are_written_as_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        let plot = LinePlot {
            title: "loss".into(),
            x_label: "step".into(),
            y_label: "mse".into(),
            log_y: true,
            series: vec![Series {
                label: "train".into(),
                points: (1..100)
                    .map(|i| (f64::from(i), 1.0 / f64::from(i)))
                    .collect(),
                band: (1..100)
                    .map(|i| (f64::from(i), 0.5 / f64::from(i), 2.0 / f64::from(i)))
                    .collect(),
            }],
        };
        plot.write_png(&path, 400, 300).unwrap();
        assert!(std::fs::read(&path).unwrap().starts_with(b"\x89PNG"));
        let bars = dir.path().join("bars.png");
        BarChart {
            title: "b".into(),
            y_label: "balanced accuracy".into(),
            y_range: Some((0.0, 1.0)),
            bars: vec![("stac".into(), 0.9, 0.02), ("variance".into(), 0.5, 0.0)],
            colors: vec![0, 1],
        }
        .write_png(&bars, 400, 300)
        .unwrap();
        assert!(std::fs::read(&bars).unwrap().starts_with(b"\x89PNG"));
        assert!(BarChart::default().write_png(&bars, 400, 300).is_err());
        let (edges, counts) = Histogram::bin(&[0.1, 0.2, 0.25, 0.9, 5.0], 0.0, 1.0, 4);
        assert_eq!(counts, vec![2.0, 1.0, 0.0, 2.0]);
        let h = Histogram {
            title: "h".into(),
            bin_edges: edges,
            groups: vec![("a".into(), counts)],
            ..Histogram::default()
        };
        let hp = dir.path().join("h.png");
        h.write_png(&hp, 300, 200).unwrap();
        assert!(std::fs::read(&hp).unwrap().starts_with(b"\x89PNG"));
        let empty = LinePlot::default()
            .write_png(&dir.path().join("e.png"), 100, 100)
            .unwrap_err();
        assert!(empty.to_string().contains("e.png"));
    }
}
