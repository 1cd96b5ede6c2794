//! Small PNG charts for people: horizontal bar charts (one value per label)
//! and line charts of named series, drawn with
//! [plotters](https://crates.io/crates/plotters) into memory with an
//! embedded font (DejaVu Sans, `assets/fonts`), so that no system fonts are
//! needed. Panels are [`RgbImage`]s: [`stack`] puts several into one figure
//! and [`save_png`] writes it.
//!
//! ```ignore
//! use vopyd::chart::{self, LineChart, Series};
//! let loss = Series::new("train", vec![(0.0, 1.2), (1.0, 0.8), (2.0, 0.6)]);
//! let spec = LineChart { title: "loss".into(), x_label: "epoch".into(), y_label: "L1".into(),
//!                        log_y: true, ..LineChart::default() };
//! chart::save_png(&chart::line_chart(&spec, &[loss])?, "loss.png".as_ref())?;
//! ```

use image::RgbImage;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// The embedded font (DejaVu Sans; its licence is in `assets/fonts/LICENSE`).
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Why a chart could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum ChartError {
    /// The data cannot be drawn (no points, non-finite values, a zero size).
    #[error("cannot draw chart {title:?}: {problem}")]
    Data {
        /// The chart's title.
        title: String,
        /// What is wrong with the data.
        problem: String,
    },
    /// plotters failed while drawing.
    #[error("drawing chart {title:?} failed: {reason}")]
    Draw {
        /// The chart's title.
        title: String,
        /// plotters' error.
        reason: String,
    },
    /// The PNG could not be written.
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file.
        path: String,
        /// The encoder's or the OS's error.
        reason: String,
    },
}

/// A named line of (x, y) points, in drawing order.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// Points; non-finite ones are an error.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from its name and points.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            points,
        }
    }
}

/// Layout of a line chart.
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    /// Caption above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Logarithmic y axis (every y must then be positive), as for loss curves.
    pub log_y: bool,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Where the legend sits, to keep it off the lines a chart must show.
    pub legend: LegendCorner,
}

/// Where a line chart's legend sits inside the plot area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LegendCorner {
    /// Right, halfway up: the default, plotters' own.
    #[default]
    MiddleRight,
    /// Top right.
    UpperRight,
    /// Top, centred.
    UpperMiddle,
    /// Top left.
    UpperLeft,
    /// Bottom right.
    LowerRight,
    /// Bottom left.
    LowerLeft,
    /// Under the plot, outside the data, in as many columns as the names
    /// allow: for charts with many series, whose legend would cover lines
    /// anywhere inside.
    Below,
}

impl LegendCorner {
    fn position(self) -> SeriesLabelPosition {
        match self {
            LegendCorner::MiddleRight => SeriesLabelPosition::MiddleRight,
            LegendCorner::UpperRight => SeriesLabelPosition::UpperRight,
            LegendCorner::UpperMiddle => SeriesLabelPosition::UpperMiddle,
            LegendCorner::UpperLeft => SeriesLabelPosition::UpperLeft,
            LegendCorner::LowerRight => SeriesLabelPosition::LowerRight,
            LegendCorner::LowerLeft => SeriesLabelPosition::LowerLeft,
            LegendCorner::Below => unreachable!("drawn outside the plot by line_chart"),
        }
    }
}

/// Height of one legend row drawn below a plot, pixels.
const LEGEND_ROW: u32 = 22;

/// Columns and rows of a legend below a plot `width` wide for these names.
fn legend_grid(width: u32, names: &[&str]) -> (usize, usize) {
    // DejaVu Sans at 14 px averages under 8 px a character; 40 px for the
    // line sample and the gap.
    let widest = names.iter().map(|n| n.chars().count()).max().unwrap_or(0) as u32 * 8 + 40;
    let columns = ((width.saturating_sub(80)) / widest.max(1)).clamp(1, names.len().max(1) as u32);
    let rows = names.len().div_ceil(columns as usize);
    (columns as usize, rows)
}

/// An axis value as people write counts: an integer without a decimal
/// point (and with thousands separators), anything else as it is.
fn tick_label(v: &f64) -> String {
    let r = v.round();
    if (v - r).abs() > 1e-9 * r.abs().max(1.0) {
        return format!("{v}");
    }
    let digits = format!("{}", r.abs() as u64);
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    if r < 0.0 {
        out.insert(0, '-');
    }
    out
}

impl Default for LineChart {
    fn default() -> LineChart {
        LineChart {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            log_y: false,
            width: 900,
            height: 500,
            legend: LegendCorner::default(),
        }
    }
}

/// Layout of a horizontal bar chart: one bar per label, the value along x.
#[derive(Clone, Debug, PartialEq)]
pub struct BarChart {
    /// Caption above the plot.
    pub title: String,
    /// Label of the value axis.
    pub value_label: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels; [`BarChart::height_for`] gives one that fits the bars.
    pub height: u32,
}

impl BarChart {
    /// A height that gives each of `bars` bars room for its label.
    pub fn height_for(bars: usize) -> u32 {
        (110 + 28 * bars as u32).max(200)
    }
}

/// Dark colours after Tableau 10's, so that charts of more than ten series
/// (round 4's learning curves with their reference lines) do not draw two
/// series alike: black, dark slate, maroon, navy, olive, dark green.
const AFTER_TABLEAU10: [[u8; 3]; 6] = [
    [0, 0, 0],
    [47, 79, 79],
    [128, 0, 0],
    [0, 0, 128],
    [128, 128, 0],
    [0, 100, 0],
];

/// Colour `i` of the palette as RGB: Tableau 10, then six dark colours, then
/// again from the start. Series `i` of a line chart is drawn in it, and
/// every bar in colour 0.
pub fn colour(i: usize) -> [u8; 3] {
    let n = colorous::TABLEAU10.len();
    let i = i % (n + AFTER_TABLEAU10.len());
    if i < n {
        let c = colorous::TABLEAU10[i];
        [c.r, c.g, c.b]
    } else {
        AFTER_TABLEAU10[i - n]
    }
}

fn plot_colour(i: usize) -> RGBColor {
    let [r, g, b] = colour(i);
    RGBColor(r, g, b)
}

fn register_font() {
    static DONE: OnceLock<()> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font {FAMILY} parses"));
    });
}

/// Runs `draw` on a white `width × height` canvas and returns the pixels.
fn render(
    title: &str,
    width: u32,
    height: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<RgbImage, ChartError> {
    if width < 64 || height < 64 {
        return Err(ChartError::Data {
            title: title.into(),
            problem: format!("{width}x{height} pixels is too small (at least 64x64)"),
        });
    }
    register_font();
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        draw(&root).map_err(|reason| ChartError::Draw {
            title: title.into(),
            reason,
        })?;
        root.present().map_err(|e| ChartError::Draw {
            title: title.into(),
            reason: e.to_string(),
        })?;
    }
    Ok(RgbImage::from_raw(width, height, buf).expect("the buffer holds width × height RGB pixels"))
}

/// A horizontal bar chart of `bars` (label, value), top to bottom in the given
/// order, each bar labelled with its value.
pub fn bar_chart(spec: &BarChart, bars: &[(String, f64)]) -> Result<RgbImage, ChartError> {
    let data_err = |problem: String| ChartError::Data {
        title: spec.title.clone(),
        problem,
    };
    if bars.is_empty() {
        return Err(data_err("no bars".into()));
    }
    if let Some((l, v)) = bars.iter().find(|(_, v)| !v.is_finite() || *v < 0.0) {
        return Err(data_err(format!(
            "bar {l:?} has value {v}; values must be finite and ≥ 0"
        )));
    }
    let max = bars.iter().map(|b| b.1).fold(0.0, f64::max);
    let x_max = if max > 0.0 { max * 1.18 } else { 1.0 };
    let longest = bars.iter().map(|b| b.0.chars().count()).max().unwrap_or(1) as u32;
    let n = bars.len();
    render(&spec.title, spec.width, spec.height, |root| {
        let e = |e: &dyn std::fmt::Display| e.to_string();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(root)
            .caption(&spec.title, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size((longest * 8 + 16).min(spec.width / 2))
            .build_cartesian_2d(0.0..x_max, 0.0..n as f64)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            // The bar labels are drawn beside each bar below, not at numeric ticks.
            .y_labels(0)
            .x_desc(&spec.value_label)
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .draw()
            .map_err(|x| e(&x))?;
        // Bar k (0 = first) spans [n-k-1, n-k] in y, so the first is at the top.
        let top = |k: usize| (n - k) as f64;
        chart
            .draw_series(bars.iter().enumerate().map(|(k, (_, v))| {
                Rectangle::new(
                    [(0.0, top(k) - 0.15), (*v, top(k) - 0.85)],
                    plot_colour(0).filled(),
                )
            }))
            .map_err(|x| e(&x))?;
        let anchor = |h| {
            plotters::style::text_anchor::Pos::new(h, plotters::style::text_anchor::VPos::Center)
        };
        chart
            .draw_series(bars.iter().enumerate().map(|(k, (_, v))| {
                Text::new(
                    format_value(*v),
                    (*v + x_max * 0.01, top(k) - 0.5),
                    (FAMILY, 13)
                        .into_font()
                        .color(&BLACK)
                        .pos(anchor(plotters::style::text_anchor::HPos::Left)),
                )
            }))
            .map_err(|x| e(&x))?;
        // Labels left of the axis, on the root area (the plot area would clip them).
        for (k, (label, _)) in bars.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(0.0, top(k) - 0.5));
            root.draw(&Text::new(
                label.clone(),
                (x - 8, y),
                (FAMILY, 14)
                    .into_font()
                    .color(&BLACK)
                    .pos(anchor(plotters::style::text_anchor::HPos::Right)),
            ))
            .map_err(|x| e(&x))?;
        }
        Ok(())
    })
}

/// A value with three significant figures, the way the bar labels show it.
fn format_value(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else if v >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A line chart of `series`, each in its own colour, with a legend.
pub fn line_chart(spec: &LineChart, series: &[Series]) -> Result<RgbImage, ChartError> {
    let data_err = |problem: String| ChartError::Data {
        title: spec.title.clone(),
        problem,
    };
    let points: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .collect();
    if points.is_empty() {
        return Err(data_err("no points".into()));
    }
    for s in series {
        if let Some(p) = s
            .points
            .iter()
            .find(|(x, y)| !x.is_finite() || !y.is_finite())
        {
            return Err(data_err(format!(
                "series {:?} has the non-finite point {p:?}",
                s.name
            )));
        }
        if spec.log_y {
            if let Some(p) = s.points.iter().find(|(_, y)| *y <= 0.0) {
                return Err(data_err(format!(
                    "series {:?} has y ≤ 0 at {p:?}, which a log axis cannot show",
                    s.name
                )));
            }
        }
    }
    let (x0, x1) = padded(points.iter().map(|p| p.0), false);
    let (y0, y1) = padded(points.iter().map(|p| p.1), spec.log_y);
    let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
    let below = (spec.legend == LegendCorner::Below).then(|| legend_grid(spec.width, &names));
    render(&spec.title, spec.width, spec.height, |root| {
        root.fill(&WHITE).map_err(|x| x.to_string())?;
        let (plot, legend) = match below {
            Some((_, rows)) => {
                let legend_height = rows as u32 * LEGEND_ROW + 16;
                let (plot, legend) =
                    root.split_vertically(spec.height.saturating_sub(legend_height) as i32);
                (plot, Some(legend))
            }
            None => (root.clone(), None),
        };
        if let (Some(area), Some((columns, _))) = (&legend, below) {
            draw_legend_below(area, series, columns, spec.width)?;
        }
        let plot = &plot;
        let builder = || {
            let mut b = ChartBuilder::on(plot);
            b.caption(&spec.title, (FAMILY, 22))
                .margin(14)
                .x_label_area_size(42)
                .y_label_area_size(64);
            b
        };
        if spec.log_y {
            let chart = builder()
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|x| x.to_string())?;
            draw_lines(chart, spec, series)
        } else {
            let chart = builder()
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|x| x.to_string())?;
            draw_lines(chart, spec, series)
        }
    })
}

/// The mesh, the series and the legend, for either kind of y axis.
fn draw_lines<'a, Y>(
    mut chart: ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, Y>>,
    spec: &LineChart,
    series: &[Series],
) -> Result<(), String>
where
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(&spec.x_label)
        .y_desc(&spec.y_label)
        .x_label_formatter(&tick_label)
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 15))
        .draw()
        .map_err(|x| x.to_string())?;
    for (i, s) in series.iter().enumerate() {
        let style = plot_colour(i).stroke_width(2);
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), style))
            .map_err(|x| x.to_string())?
            .label(&s.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    if spec.legend == LegendCorner::Below {
        return Ok(());
    }
    chart
        .configure_series_labels()
        .position(spec.legend.position())
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 14))
        .draw()
        .map_err(|x| x.to_string())?;
    Ok(())
}

/// The legend of `series` in `columns` columns, row by row, under a plot.
fn draw_legend_below(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    series: &[Series],
    columns: usize,
    width: u32,
) -> Result<(), String> {
    let column_width = (width.saturating_sub(80) / columns as u32) as i32;
    for (i, s) in series.iter().enumerate() {
        let (row, column) = (i / columns, i % columns);
        let x = 70 + column as i32 * column_width;
        let y = 8 + row as i32 * LEGEND_ROW as i32 + LEGEND_ROW as i32 / 2;
        area.draw(&PathElement::new(
            vec![(x, y), (x + 24, y)],
            plot_colour(i).stroke_width(3),
        ))
        .map_err(|e| e.to_string())?;
        area.draw(&Text::new(
            s.name.clone(),
            (x + 32, y),
            (FAMILY, 14)
                .into_font()
                .color(&BLACK)
                .pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Left,
                    plotters::style::text_anchor::VPos::Center,
                )),
        ))
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Axis range of `values` with a little room, never empty.
fn padded(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if log {
        return (lo / 1.2, hi * 1.2);
    }
    let span = hi - lo;
    if span > 0.0 {
        (lo - 0.05 * span, hi + 0.05 * span)
    } else {
        (lo - 1.0, hi + 1.0)
    }
}

/// A panel that only says something, for a chart that cannot be drawn (e.g. no data of its kind).
pub fn message_panel(
    title: &str,
    message: &str,
    width: u32,
    height: u32,
) -> Result<RgbImage, ChartError> {
    render(title, width, height, |root| {
        root.fill(&WHITE).map_err(|x| x.to_string())?;
        let area = root
            .titled(title, (FAMILY, 22))
            .map_err(|x| x.to_string())?;
        let (w, h) = area.dim_in_pixel();
        area.draw(&Text::new(
            message.to_string(),
            (w as i32 / 2, h as i32 / 2),
            (FAMILY, 16).into_font().color(&RGBColor(90, 90, 90)).pos(
                plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Center,
                ),
            ),
        ))
        .map_err(|x| x.to_string())
    })
}

/// Panels one above the other, left-aligned on white, as wide as the widest.
pub fn stack(panels: &[RgbImage]) -> RgbImage {
    let width = panels.iter().map(|p| p.width()).max().unwrap_or(1);
    let height = panels.iter().map(|p| p.height()).sum::<u32>().max(1);
    let mut out = RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut y = 0;
    for p in panels {
        image::imageops::replace(&mut out, p, 0, i64::from(y));
        y += p.height();
    }
    out
}

/// Writes `image` as a PNG file.
pub fn save_png(image: &RgbImage, path: &Path) -> Result<(), ChartError> {
    image.save(path).map_err(|e| ChartError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// A vertical colour bar `width × height`: `colour_at(t)` from t = 1 at the
/// top to t = 0 at the bottom, with each tick (t, label) drawn as a short
/// line and its label to the right of the bar.
pub fn colour_bar(
    title: &str,
    width: u32,
    height: u32,
    ticks: &[(f64, String)],
    colour_at: impl Fn(f64) -> [u8; 3],
) -> Result<RgbImage, ChartError> {
    let bar = (width / 3).max(8) as i32;
    let margin = 10i32;
    render(title, width, height, |root| {
        let span = (height as i32 - 2 * margin).max(1);
        let y_of = |t: f64| margin + ((1.0 - t) * span as f64).round() as i32;
        for y in margin..margin + span {
            let t = 1.0 - (y - margin) as f64 / span as f64;
            let [r, g, b] = colour_at(t);
            root.draw(&Rectangle::new(
                [(4, y), (4 + bar, y + 1)],
                RGBColor(r, g, b).filled(),
            ))
            .map_err(|x| x.to_string())?;
        }
        for (t, label) in ticks {
            let y = y_of(*t);
            root.draw(&PathElement::new(
                vec![(4 + bar, y), (8 + bar, y)],
                BLACK.stroke_width(1),
            ))
            .map_err(|x| x.to_string())?;
            root.draw(&Text::new(
                label.clone(),
                (11 + bar, y),
                (FAMILY, 14)
                    .into_font()
                    .color(&BLACK)
                    .pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Center,
                    )),
            ))
            .map_err(|x| x.to_string())?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn non_white(img: &RgbImage) -> usize {
        img.pixels().filter(|p| p.0 != [255, 255, 255]).count()
    }

    #[test]
    fn bar_lengths_follow_the_values() {
        let spec = BarChart {
            title: "t".into(),
            value_label: "FPS".into(),
            width: 600,
            height: BarChart::height_for(2),
        };
        let img = bar_chart(&spec, &[("a".into(), 10.0), ("b".into(), 5.0)]).unwrap();
        let bar = colour(0);
        // Widest run of bar colour per row: bar a is twice as long as bar b.
        let mut runs: Vec<u32> = (0..img.height())
            .map(|y| {
                (0..img.width())
                    .filter(|&x| img.get_pixel(x, y).0 == bar)
                    .count() as u32
            })
            .filter(|&n| n > 0)
            .collect();
        runs.sort();
        runs.dedup();
        let (short, long) = (runs[0] as f64, *runs.last().unwrap() as f64);
        assert!((long / short - 2.0).abs() < 0.05, "{short} {long}");
    }

    #[test]
    fn the_palette_has_sixteen_distinct_colours_then_repeats() {
        let first: Vec<[u8; 3]> = (0..16).map(colour).collect();
        for (i, a) in first.iter().enumerate() {
            for b in &first[i + 1..] {
                assert_ne!(a, b, "colour {i} repeats within 16");
            }
        }
        assert_eq!(colour(16), colour(0));
        let t = colorous::TABLEAU10[3];
        assert_eq!(
            colour(3),
            [t.r, t.g, t.b],
            "Tableau 10 first, as charts had it"
        );
    }

    #[test]
    fn line_chart_draws_every_series_colour() {
        let spec = LineChart {
            title: "loss".into(),
            log_y: true,
            ..LineChart::default()
        };
        let a = Series::new("a", vec![(0.0, 1.0), (1.0, 0.5), (2.0, 0.25)]);
        let b = Series::new("b", vec![(0.0, 2.0), (2.0, 0.1)]);
        let img = line_chart(&spec, &[a, b]).unwrap();
        assert_eq!(img.dimensions(), (900, 500));
        for i in 0..2 {
            let c = colour(i);
            assert!(img.pixels().any(|p| p.0 == c), "series {i} not drawn");
        }
    }

    #[test]
    fn the_legend_sits_where_asked() {
        // The legend's border and text are the only near-black in the plot's
        // top band away from the axes (the grid is grey), so its corner holds
        // far more of those pixels.
        let series = [Series::new("a series", vec![(0.0, 0.0), (1.0, 0.0)])];
        let black_in = |img: &RgbImage, columns: std::ops::Range<u32>| {
            (40..120)
                .flat_map(|y| columns.clone().map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&c| c < 60))
                .count()
        };
        for (corner, left_has_it) in [
            (LegendCorner::UpperLeft, true),
            (LegendCorner::UpperRight, false),
        ] {
            let spec = LineChart {
                legend: corner,
                ..LineChart::default()
            };
            let img = line_chart(&spec, &series).unwrap();
            let (left, right) = (black_in(&img, 100..400), black_in(&img, 550..880));
            assert_eq!(
                left > 4 * right,
                left_has_it,
                "{corner:?}: {left} left, {right} right"
            );
            assert_eq!(
                right > 4 * left,
                !left_has_it,
                "{corner:?}: {left} left, {right} right"
            );
        }
    }

    #[test]
    fn integral_ticks_read_as_counts() {
        assert_eq!(tick_label(&0.0), "0");
        assert_eq!(tick_label(&5000.0), "5,000");
        assert_eq!(tick_label(&27000.0), "27,000");
        assert_eq!(tick_label(&1234567.0), "1,234,567");
        assert_eq!(tick_label(&-2500.0), "-2,500");
        assert_eq!(tick_label(&0.25), "0.25");
    }

    #[test]
    fn a_legend_below_keeps_off_the_plot() {
        let names = ["first series", "second series", "third series"];
        let series: Vec<Series> = names
            .iter()
            .enumerate()
            .map(|(i, n)| Series::new(*n, vec![(0.0, i as f64), (1.0, i as f64 + 0.5)]))
            .collect();
        let spec = LineChart {
            legend: LegendCorner::Below,
            ..LineChart::default()
        };
        let img = line_chart(&spec, &series).unwrap();
        assert_eq!(img.dimensions(), (900, 500));
        // Short names fit in one row: the band below the x axis labels is the
        // legend, and it holds a swatch of every colour.
        let (_, rows) = legend_grid(900, &names);
        assert_eq!(rows, 1);
        let band = 500 - (rows as u32 * LEGEND_ROW + 16);
        for i in 0..3 {
            let c = colour(i);
            let in_band = (band..500)
                .flat_map(|y| (0..900).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 == c)
                .count();
            assert!(
                in_band > 20,
                "series {i}: {in_band} pixels in the legend band"
            );
        }
        // Long names take more rows, never more than one name a column.
        let long = ["a name long enough that three of them do not fit one row"; 3];
        assert_eq!(legend_grid(900, &long), (1, 3));
    }

    #[test]
    fn bad_data_is_named() {
        let spec = LineChart {
            title: "loss".into(),
            log_y: true,
            ..LineChart::default()
        };
        let e = line_chart(&spec, &[Series::new("val", vec![(0.0, 0.0)])])
            .unwrap_err()
            .to_string();
        assert!(e.contains("val") && e.contains("log"), "{e}");
        let e = bar_chart(
            &BarChart {
                title: "fps".into(),
                value_label: String::new(),
                width: 300,
                height: 200,
            },
            &[("x".into(), f64::NAN)],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("\"x\""), "{e}");
    }

    #[test]
    fn message_and_stack() {
        let m = message_panel("layers", "no GPU run", 400, 120).unwrap();
        assert!(non_white(&m) > 100, "text drawn");
        let s = stack(&[m.clone(), RgbImage::new(300, 50)]);
        assert_eq!(s.dimensions(), (400, 170));
    }
}
