//! The report's figures, drawn once per backend: SVG (text as `<text>`, for
//! papers) and PNG (text rasterised by ab_glyph from the DejaVu Sans font
//! shipped in `experiments/assets/`, so the output is the same on every
//! machine, with or without system fonts).
//!
//! Every axis is linear in "axis space": a log axis plots log10 of the values
//! and an axis of categories plots their index, with tick positions and labels
//! chosen here. One chart type serves every figure, and the ticks are where a
//! reader wants them (decades; the swept values themselves).

use super::{Layout, ReportError, RunData, quantile_of, value_label};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans (Bitstream Vera licence, `experiments/assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Register the shipped font with plotters (once per process).
fn register_font() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| "the shipped font DejaVuSans.ttf is not a valid font".to_string())
    })
    .clone()
}

/// Okabe-Ito colours (distinguishable with the common colour-vision
/// deficiencies), yellow darkened for a white background.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(153, 119, 0),
];

fn colour(arm: usize) -> RGBColor {
    PALETTE[arm % PALETTE.len()]
}

/// A figure that can draw itself on any plotters backend.
pub(crate) trait Figure {
    /// Width and height, pixels (SVG user units).
    fn size(&self) -> (u32, u32);
    /// Draw on `root` (already filled white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// Write `fig` as `dir/stem.svg` and `dir/stem.png`.
pub(crate) fn save(fig: &impl Figure, dir: &Path, stem: &str) -> Result<[PathBuf; 2], ReportError> {
    let (w, h) = fig.size();
    let svg_path = dir.join(format!("{stem}.svg"));
    let png_path = dir.join(format!("{stem}.png"));
    let plot_err = |path: &Path| {
        let file = path.display().to_string();
        move |message: String| ReportError::Plot { file, message }
    };
    register_font().map_err(plot_err(&svg_path))?;

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| fig.draw(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
            .map_err(plot_err(&svg_path))?;
    }
    write_file(&svg_path, svg.as_bytes())?;

    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| fig.draw(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
            .map_err(plot_err(&png_path))?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        w,
        h,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| plot_err(&png_path)(e.to_string()))?;
    write_file(&png_path, &png)?;
    Ok([svg_path, png_path])
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    std::fs::write(path, bytes).map_err(|e| ReportError::Write {
        file: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// A tick label: up to three significant digits, trailing zeros dropped.
fn tick_label(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let magnitude = v.abs().log10().floor() as i32;
    let decimals = (2 - magnitude).clamp(0, 6) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Ticks at 1, 2 or 5 times a power of ten, about `target` of them in [lo, hi].
fn nice_ticks(lo: f64, hi: f64, target: usize, integer: bool) -> Vec<f64> {
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let raw = span / target.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let mut step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    if integer {
        step = step.max(1.0).round();
    }
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// One axis, in axis space (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    log: bool,
    /// Axis-space range.
    lo: f64,
    hi: f64,
    /// Labelled ticks and grid-only ticks, axis space.
    ticks: Vec<f64>,
    light: Vec<f64>,
    /// Tick labels by axis-space position (categories, or values as given).
    names: Vec<(f64, String)>,
    /// Appended to every numeric label (e.g. " %").
    unit: &'static str,
}

impl Axis {
    /// A linear axis over [lo, hi] with nice ticks.
    fn linear(lo: f64, hi: f64, integer: bool) -> Self {
        Self {
            log: false,
            lo,
            hi,
            ticks: nice_ticks(lo, hi, 8, integer),
            light: Vec::new(),
            names: Vec::new(),
            unit: "",
        }
    }

    /// A log axis over whole decades around [lo, hi] (both > 0).
    fn log(lo: f64, hi: f64) -> Self {
        let (d0, d1) = (
            lo.log10().floor(),
            hi.log10().ceil().max(lo.log10().floor() + 1.0),
        );
        let few = d1 - d0 <= 2.0;
        let mut ticks = Vec::new();
        let mut light = Vec::new();
        let mut d = d0;
        while d <= d1 {
            ticks.push(d);
            if d < d1 {
                for m in 2..10 {
                    let t = d + f64::from(m).log10();
                    if few && (m == 2 || m == 5) {
                        ticks.push(t);
                    } else {
                        light.push(t);
                    }
                }
            }
            d += 1.0;
        }
        Self {
            log: true,
            lo: d0,
            hi: d1,
            ticks,
            light,
            names: Vec::new(),
            unit: "",
        }
    }

    /// An axis with a tick at each of `values` (labelled as given), log if
    /// asked; padded so the end points are not on the frame.
    fn at_values(values: &[(f64, String)], log: bool) -> Self {
        let t = |v: f64| if log { v.log10() } else { v };
        let ts: Vec<f64> = values.iter().map(|(v, _)| t(*v)).collect();
        let (min, max) = ts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let pad = if max > min { 0.08 * (max - min) } else { 0.5 };
        Self {
            log: false, // values are already in axis space
            lo: min - pad,
            hi: max + pad,
            ticks: ts.clone(),
            light: Vec::new(),
            names: ts
                .into_iter()
                .zip(values.iter().map(|(_, s)| s.clone()))
                .collect(),
            unit: "",
        }
    }

    /// Axis-space position of a value (a log axis clamps to its lower end).
    fn t(&self, v: f64) -> f64 {
        if self.log {
            v.max(10f64.powf(self.lo)).log10()
        } else {
            v
        }
    }

    fn coord(&self) -> AxisCoord {
        AxisCoord {
            inner: (self.lo..self.hi).into(),
            bold: self.ticks.clone(),
            light: self.light.clone(),
        }
    }

    fn label(&self, t: f64) -> String {
        if !self.names.is_empty() {
            return self
                .names
                .iter()
                .find(|(p, _)| (p - t).abs() < 1e-9)
                .map(|(_, s)| s.clone())
                .unwrap_or_default();
        }
        let v = if self.log { 10f64.powf(t) } else { t };
        format!("{}{}", tick_label(v), self.unit)
    }
}

/// A linear f64 axis with the ticks given. (plotters' `WithKeyPoints` over an
/// f64 range cannot take label formatters: its format option is not the default.)
struct AxisCoord {
    inner: RangedCoordf64,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl Ranged for AxisCoord {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.light.clone()
        } else {
            self.bold.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.inner.range()
    }
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<AxisCoord, AxisCoord>>;

/// Text sizes, pixels.
struct Fonts {
    caption: u32,
    desc: u32,
    label: u32,
}

/// A chart with a frame, grid, ticks and axis descriptions.
fn chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: Option<&str>,
    x: &Axis,
    y: &Axis,
    (x_desc, y_desc): (&str, &str),
    fonts: &Fonts,
) -> Result<Chart<'a, DB>, String> {
    // Room for the widest tick label (DejaVu Sans digits are ~0.62 em wide).
    let widest = y
        .ticks
        .iter()
        .map(|t| y.label(*t).chars().count())
        .max()
        .unwrap_or(1) as f64;
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(14)
        .margin_right(24)
        .x_label_area_size(fonts.label + fonts.desc + 24)
        .y_label_area_size(fonts.desc + 24 + (f64::from(fonts.label) * 0.62 * widest) as u32);
    if let Some(c) = caption {
        builder.caption(c, (FAMILY, fonts.caption));
    }
    let mut chart = builder
        .build_cartesian_2d(x.coord(), y.coord())
        .map_err(|e| e.to_string())?;
    let x_fmt = |t: &f64| x.label(*t);
    let y_fmt = |t: &f64| y.label(*t);
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, fonts.label))
        .axis_desc_style((FAMILY, fonts.desc))
        .bold_line_style(RGBColor(220, 220, 220))
        .light_line_style(RGBColor(242, 242, 242))
        .axis_style(RGBColor(90, 90, 90))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
    size: u32,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .margin(10)
        .legend_area_size(34)
        .label_font((FAMILY, size))
        .background_style(WHITE.mix(0.88))
        .border_style(RGBColor(150, 150, 150))
        .draw()
        .map_err(|e| e.to_string())
}

/// A grid of `n` panels: columns, rows.
fn grid(n: usize) -> (usize, usize) {
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    (cols, n.div_ceil(cols).max(1))
}

fn note<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, text: &str) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let style = TextStyle::from((FAMILY, 22).into_font())
        .color(&RGBColor(90, 90, 90))
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Center,
        ));
    area.draw(&Text::new(
        text.to_string(),
        ((w / 2) as i32, (h / 2) as i32),
        style,
    ))
    .map_err(|e| e.to_string())
}

// ---------------------------------------------------------------- error vs move

/// One group's error quantiles at moves 0..=x_max.
#[derive(Debug, Clone)]
struct Curve {
    label: String,
    arm: usize,
    /// p10, p25, p50, p75, p90 at each move.
    q: [Vec<f64>; 5],
}

/// True 3-D error against move number, one panel per sweep cell.
#[derive(Debug, Clone)]
pub(crate) struct ErrorFigure {
    /// (panel title, curves).
    panels: Vec<(Option<String>, Vec<Curve>)>,
    x: Axis,
    y: Axis,
    /// Median probe moves per trial.
    pub probes: f64,
    /// Whether trials had different numbers of probe moves.
    pub probes_vary: bool,
    /// The last move shown.
    pub x_max: usize,
    /// Log y axis.
    pub log_y: bool,
    /// Trials with no error curve (no ground truth).
    pub without_truth: usize,
}

impl ErrorFigure {
    pub(crate) fn new(data: &RunData, layout: &Layout) -> Self {
        let mut ends: Vec<f64> = Vec::new();
        let mut probes: Vec<f64> = Vec::new();
        let mut without_truth = 0;
        for r in data.records.iter().flatten() {
            if r.error_mm.is_empty() {
                without_truth += 1;
            } else {
                ends.push((r.error_mm.len() - 1) as f64);
                probes.push(r.probe_moves as f64);
            }
        }
        let x_max = (quantile_of(&mut ends, 0.95).ceil() as usize).max(1);
        let probes_vary = probes.windows(2).any(|w| w[0] != w[1]);
        let probes = quantile_of(&mut probes, 0.5);

        let curve = |g: usize, label: String, arm: usize| -> Option<Curve> {
            let series: Vec<&Vec<f64>> = data.records[g]
                .iter()
                .map(|r| &r.error_mm)
                .filter(|e| !e.is_empty())
                .collect();
            if series.is_empty() {
                return None;
            }
            let mut q: [Vec<f64>; 5] = Default::default();
            for k in 0..=x_max {
                let mut at_k: Vec<f64> = series.iter().map(|e| e[k.min(e.len() - 1)]).collect();
                for (slot, p) in q.iter_mut().zip([0.1, 0.25, 0.5, 0.75, 0.9]) {
                    slot.push(quantile_of(&mut at_k, p));
                }
            }
            Some(Curve { label, arm, q })
        };
        let panels: Vec<(Option<String>, Vec<Curve>)> = if layout.cells.len() <= 1 {
            let curves = (0..data.summary.groups.len())
                .filter_map(|g| curve(g, data.summary.groups[g].name.clone(), layout.place[g].0))
                .collect();
            vec![(None, curves)]
        } else {
            (0..layout.cells.len())
                .map(|c| {
                    let curves = (0..data.summary.groups.len())
                        .filter(|&g| layout.place[g].1 == c)
                        .filter_map(|g| {
                            let arm = layout.place[g].0;
                            curve(g, layout.arms[arm].clone(), arm)
                        })
                        .collect();
                    (Some(layout.cell_label(c)), curves)
                })
                .collect()
        };

        let (mut lo, mut hi) = (f64::INFINITY, 0f64);
        for (_, curves) in &panels {
            for c in curves {
                for v in c.q.iter().flatten().filter(|v| v.is_finite()) {
                    hi = hi.max(*v);
                    if *v > 0.0 {
                        lo = lo.min(*v);
                    }
                }
            }
        }
        let have = hi > 0.0 && lo.is_finite();
        let log_y = have && hi / lo >= 100.0;
        let y = if log_y {
            Axis::log(lo, hi)
        } else if have {
            Axis::linear(0.0, hi * 1.05, false)
        } else {
            Axis::linear(0.0, 1.0, false)
        };
        Self {
            panels,
            x: Axis::linear(0.0, x_max as f64, true),
            y,
            probes,
            probes_vary,
            x_max,
            log_y,
            without_truth,
        }
    }

    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        title: Option<&str>,
        curves: &[Curve],
        fonts: &Fonts,
    ) -> Result<(), String> {
        if curves.is_empty() {
            return note(area, "no ground truth: no 3-D error to plot");
        }
        let mut chart = chart(
            area,
            title,
            &self.x,
            &self.y,
            ("move number (probes first)", "true 3-D error (mm)"),
            fonts,
        )?;
        let y = &self.y;
        let band = |lower: &[f64], upper: &[f64]| -> Vec<(f64, f64)> {
            let ok: Vec<usize> = (0..lower.len())
                .filter(|&k| lower[k].is_finite() && upper[k].is_finite())
                .collect();
            ok.iter()
                .map(|&k| (k as f64, y.t(upper[k])))
                .chain(ok.iter().rev().map(|&k| (k as f64, y.t(lower[k]))))
                .collect()
        };
        for c in curves {
            let col = colour(c.arm);
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band(&c.q[0], &c.q[4]),
                    col.mix(0.10).filled(),
                )))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band(&c.q[1], &c.q[3]),
                    col.mix(0.22).filled(),
                )))
                .map_err(|e| e.to_string())?;
        }
        if self.probes.is_finite() && self.probes > 0.0 {
            let p = self.probes;
            chart
                .draw_series(DashedLineSeries::new(
                    [(p, self.y.lo), (p, self.y.hi)],
                    8,
                    5,
                    RGBColor(110, 110, 110).stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(std::iter::once(Text::new(
                    " probes end",
                    (p, self.y.hi),
                    TextStyle::from((FAMILY, fonts.label).into_font())
                        .color(&RGBColor(90, 90, 90))
                        .pos(plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Left,
                            plotters::style::text_anchor::VPos::Top,
                        )),
                )))
                .map_err(|e| e.to_string())?;
        }
        for c in curves {
            let col = colour(c.arm);
            let points: Vec<(f64, f64)> = c.q[2]
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(k, v)| (k as f64, y.t(*v)))
                .collect();
            chart
                .draw_series(LineSeries::new(points, col.stroke_width(3)))
                .map_err(|e| e.to_string())?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 26, y)], col.stroke_width(4))
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, fonts.label)
    }
}

impl Figure for ErrorFigure {
    fn size(&self) -> (u32, u32) {
        if self.panels.len() == 1 {
            (1200, 760)
        } else {
            let (cols, rows) = grid(self.panels.len());
            (720 * cols as u32, 480 * rows as u32 + 60)
        }
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let title = "True 3-D error against move number: median, 25-75 % and 10-90 % bands";
        if self.panels.len() == 1 {
            let fonts = Fonts {
                caption: 26,
                desc: 22,
                label: 18,
            };
            let (_, curves) = &self.panels[0];
            return self.panel(root, Some(title), curves, &fonts);
        }
        let fonts = Fonts {
            caption: 20,
            desc: 18,
            label: 15,
        };
        let root = root
            .margin(8, 0, 0, 0)
            .titled(title, (FAMILY, 28))
            .map_err(|e| e.to_string())?;
        let (cols, rows) = grid(self.panels.len());
        for (area, (t, curves)) in root.split_evenly((rows, cols)).iter().zip(&self.panels) {
            self.panel(area, t.as_deref(), curves, &fonts)?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- histograms

/// One histogram in a panel: a group's final errors.
#[derive(Debug, Clone)]
struct Hist {
    label: String,
    arm: usize,
    counts: Vec<usize>,
    /// Trials without a final error (no ground truth).
    missing: usize,
}

/// Final-error histograms on shared bins and axes: without a sweep one panel
/// per group; with one, one panel per cell with the arms overlaid.
#[derive(Debug, Clone)]
pub(crate) struct HistFigure {
    /// (panel title, histograms).
    panels: Vec<(String, Vec<Hist>)>,
    /// Bin edges, value space.
    edges: Vec<f64>,
    x: Axis,
    y: Axis,
    success_mm: f64,
}

impl HistFigure {
    pub(crate) fn new(data: &RunData, layout: &Layout, success_mm: f64) -> Self {
        let finite: Vec<f64> = data
            .records
            .iter()
            .flatten()
            .map(|r| r.final_error_mm)
            .filter(|v| v.is_finite())
            .collect();
        let min_pos = finite
            .iter()
            .copied()
            .filter(|v| *v > 0.0)
            .fold(f64::INFINITY, f64::min);
        let hi = finite.iter().copied().fold(success_mm, f64::max);
        let lo = min_pos.min(success_mm);
        let log_x = lo.is_finite() && hi / lo > 10.0;
        let (x, edges) = if log_x {
            let axis = Axis::log(lo, hi);
            // Six bins per decade over the axis's whole decades.
            let n = ((axis.hi - axis.lo) * 6.0).round() as usize;
            let edges = (0..=n)
                .map(|i| 10f64.powf(axis.lo + i as f64 / 6.0))
                .collect();
            (axis, edges)
        } else {
            let top = hi * 1.15;
            let edges = (0..=25).map(|i| top * i as f64 / 25.0).collect();
            (Axis::linear(0.0, top, false), edges)
        };
        let edges: Vec<f64> = edges;
        let bins = edges.len() - 1;
        let hist = |g: usize, label: String| {
            let mut counts = vec![0; bins];
            let mut missing = 0;
            for r in &data.records[g] {
                let v = r.final_error_mm;
                if !v.is_finite() {
                    missing += 1;
                    continue;
                }
                // The last edge with edge <= v, clamped into the bins.
                let i = edges.partition_point(|e| *e <= v).saturating_sub(1);
                counts[i.min(bins - 1)] += 1;
            }
            Hist {
                label,
                arm: layout.place[g].0,
                counts,
                missing,
            }
        };
        let groups = &data.summary.groups;
        let overlaid = layout.cells.len() > 1;
        let panels: Vec<(String, Vec<Hist>)> = if overlaid {
            (0..layout.cells.len())
                .map(|c| {
                    let hists = (0..groups.len())
                        .filter(|&g| layout.place[g].1 == c)
                        .map(|g| {
                            let label = format!(
                                "{}: {}/{} succeeded",
                                layout.arms[layout.place[g].0],
                                groups[g].succeeded,
                                groups[g].trials
                            );
                            hist(g, label)
                        })
                        .collect();
                    (layout.cell_label(c), hists)
                })
                .collect()
        } else {
            (0..groups.len())
                .map(|g| {
                    let title = format!(
                        "{}: {}/{} succeeded",
                        groups[g].name, groups[g].succeeded, groups[g].trials
                    );
                    (title, vec![hist(g, String::new())])
                })
                .collect()
        };
        let top = panels
            .iter()
            .flat_map(|p| p.1.iter().flat_map(|h| h.counts.iter().copied()))
            .max()
            .unwrap_or(0)
            .max(1);
        // Overlaid panels keep their top third for the legend.
        let headroom = if overlaid { 1.6 } else { 1.12 };
        let y = Axis::linear(0.0, (top as f64 * headroom).ceil(), true);
        Self {
            panels,
            edges,
            x,
            y,
            success_mm,
        }
    }
}

impl Figure for HistFigure {
    fn size(&self) -> (u32, u32) {
        let (cols, rows) = grid(self.panels.len());
        (640 * cols as u32, 420 * rows as u32 + 60)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts {
            caption: 20,
            desc: 18,
            label: 15,
        };
        let root = root
            .margin(8, 0, 0, 0)
            .titled(
                "Final true 3-D error per group (dashed: success threshold)",
                (FAMILY, 28),
            )
            .map_err(|e| e.to_string())?;
        let (cols, rows) = grid(self.panels.len());
        let threshold = format!("success ≤ {} mm", tick_label(self.success_mm));
        for (area, (title, hists)) in root.split_evenly((rows, cols)).iter().zip(&self.panels) {
            let mut chart = chart(
                area,
                Some(title),
                &self.x,
                &self.y,
                ("final error (mm)", "trials"),
                &fonts,
            )?;
            let x = &self.x;
            let overlaid = hists.len() > 1;
            for h in hists {
                let col = colour(h.arm);
                let bars = h
                    .counts
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| **c > 0)
                    .map(|(i, c)| {
                        [
                            (x.t(self.edges[i]), 0.0),
                            (x.t(self.edges[i + 1]), *c as f64),
                        ]
                    });
                let fill = if overlaid { 0.22 } else { 0.45 };
                chart
                    .draw_series(
                        bars.clone()
                            .map(|b| Rectangle::new(b, col.mix(fill).filled())),
                    )
                    .map_err(|e| e.to_string())?;
                let outline =
                    chart
                        .draw_series(bars.map(|b| {
                            Rectangle::new(b, col.stroke_width(if overlaid { 2 } else { 1 }))
                        }))
                        .map_err(|e| e.to_string())?;
                if overlaid {
                    outline.label(h.label.clone()).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 6), (x + 20, y + 6)], col.mix(0.5).filled())
                    });
                }
            }
            let t = x.t(self.success_mm);
            let line = chart
                .draw_series(DashedLineSeries::new(
                    [(t, 0.0), (t, self.y.hi)],
                    8,
                    5,
                    BLACK.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            if overlaid {
                // The legend holds the top of the panel: the threshold goes in it.
                line.label(threshold.clone()).legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2))
                });
            }
            // Labels beside the line, on the side with more room.
            let right_half = t > (x.lo + x.hi) / 2.0;
            let (h_pos, pad) = if right_half {
                (plotters::style::text_anchor::HPos::Right, ("", " "))
            } else {
                (plotters::style::text_anchor::HPos::Left, (" ", ""))
            };
            let text_style = TextStyle::from((FAMILY, fonts.label).into_font()).pos(
                plotters::style::text_anchor::Pos::new(
                    h_pos,
                    plotters::style::text_anchor::VPos::Top,
                ),
            );
            let mut texts = Vec::new();
            if !overlaid {
                texts.push(format!("{}{threshold}{}", pad.0, pad.1));
            }
            let missing: usize = hists.iter().map(|h| h.missing).sum();
            if missing > 0 {
                texts.push(format!(
                    "{}{missing} trials without a final error{}",
                    pad.0, pad.1
                ));
            }
            let top = if overlaid { 0.6 } else { 0.97 };
            for (i, text) in texts.into_iter().enumerate() {
                chart
                    .draw_series(std::iter::once(Text::new(
                        text,
                        (t, self.y.hi * (top - 0.08 * i as f64)),
                        text_style.clone(),
                    )))
                    .map_err(|e| e.to_string())?;
            }
            if overlaid {
                legend(&mut chart, SeriesLabelPosition::UpperRight, fonts.label)?;
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------- success vs key

/// Success rate against one swept key, one line per arm.
pub(crate) struct SuccessFigure<'a> {
    /// The key's values and the pooled rates.
    pub sweep: &'a super::KeySweep,
    /// The arms' names.
    pub layout: &'a Layout,
}

impl Figure for SuccessFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts {
            caption: 26,
            desc: 22,
            label: 18,
        };
        let values = &self.sweep.values;
        let numeric: Option<Vec<f64>> = values.iter().map(|v| v.as_f64()).collect();
        let (x, pos): (Axis, Vec<f64>) = match numeric {
            Some(nums) => {
                let log = nums.iter().all(|v| *v > 0.0)
                    && nums.iter().copied().fold(0.0, f64::max)
                        / nums.iter().copied().fold(f64::INFINITY, f64::min)
                        >= 10.0;
                let labelled: Vec<(f64, String)> = nums
                    .iter()
                    .zip(values)
                    .map(|(n, v)| (*n, value_label(v)))
                    .collect();
                let pos = nums
                    .iter()
                    .map(|v| if log { v.log10() } else { *v })
                    .collect();
                (Axis::at_values(&labelled, log), pos)
            }
            None => {
                let labelled: Vec<(f64, String)> = values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (i as f64, value_label(v)))
                    .collect();
                (
                    Axis::at_values(&labelled, false),
                    (0..values.len()).map(|i| i as f64).collect(),
                )
            }
        };
        let mut y = Axis::linear(0.0, 100.0, false);
        y.lo = -3.0;
        y.hi = 103.0;
        y.ticks = (0..=10).map(|i| f64::from(i) * 10.0).collect();
        y.unit = " %";
        let caption = format!("Success rate against {}", self.sweep.key);
        let mut chart = chart(
            root,
            Some(&caption),
            &x,
            &y,
            (&self.sweep.key, "success rate (95 % Wilson interval)"),
            &fonts,
        )?;
        let arms = self.sweep.rates.len();
        let dodge = 0.012 * (x.hi - x.lo);
        for (a, rates) in self.sweep.rates.iter().enumerate() {
            let col = colour(a);
            let shift = (a as f64 - (arms as f64 - 1.0) / 2.0) * dodge;
            let points: Vec<(f64, f64, (f64, f64))> = rates
                .iter()
                .zip(&pos)
                .filter(|(r, _)| r.trials > 0)
                .map(|(r, p)| {
                    let (lo, hi) = r.wilson();
                    (p + shift, 100.0 * r.rate(), (100.0 * lo, 100.0 * hi))
                })
                .collect();
            chart
                .draw_series(points.iter().map(|&(px, _, (lo, hi))| {
                    PathElement::new(vec![(px, lo), (px, hi)], col.mix(0.7).stroke_width(2))
                }))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&(px, py, _)| Circle::new((px, py), 6, col.filled())),
                )
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|&(px, py, _)| (px, py)),
                    col.stroke_width(3),
                ))
                .map_err(|e| e.to_string())?
                .label(self.layout.arms[a].clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 26, y)], col.stroke_width(4))
                });
        }
        legend(&mut chart, SeriesLabelPosition::LowerLeft, fonts.label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_numbers_in_range() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5, false),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        assert_eq!(nice_ticks(0.0, 3.0, 8, true), vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(100.0), "100");
        assert_eq!(tick_label(2.5), "2.5");
    }

    #[test]
    fn log_axes_span_whole_decades() {
        let a = Axis::log(0.3, 45.0);
        assert_eq!((a.lo, a.hi), (-1.0, 2.0));
        assert_eq!(a.label(1.0), "10");
        assert!((a.t(0.001) - -1.0).abs() < 1e-12, "clamped to the axis");
    }
}
