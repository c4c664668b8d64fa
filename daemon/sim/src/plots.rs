//! PNG figures of a simulator trace, after the chapter's Figures 15.9–15.12.
//!
//! Text is rasterised by plotters' pure-Rust `ab_glyph` path from an embedded DejaVu Sans,
//! so the figures render the same on a machine with no system fonts or fontconfig.
//! Legends sit in a strip right of each panel so they never cover the data.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use vservo_math::MAX_FEATURES;

use crate::trace::TraceRow;

/// What the figures need besides the trace itself.
#[derive(Clone, Debug)]
pub struct PlotMeta {
    /// Scenario name, shown in every figure title.
    pub title: String,
    /// Servo law (e.g. "PBVS"), shown in every figure title.
    pub law: String,
    /// Image width and height in pixels: the border drawn in the image-plane plot.
    pub resolution: [u32; 2],
    /// Goal pixel positions (u*, v*) of each feature; the image errors are taken from them.
    pub goal_features: [[f64; 2]; MAX_FEATURES],
}

/// Why the figures could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The output directory could not be created.
    #[error("cannot create plot directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// There is nothing to plot.
    #[error("the trace has no rows to plot")]
    EmptyTrace,
    /// A row claims more features than its array holds.
    #[error("row {row}: feature count {count} exceeds the maximum {max}")]
    TooManyFeatures {
        row: usize,
        count: usize,
        max: usize,
    },
    /// The embedded font did not parse (a broken build, not a runtime condition).
    #[error("the embedded DejaVu Sans font was rejected by the rasteriser")]
    Font,
    /// Drawing or encoding/saving one PNG failed (this includes its file I/O).
    #[error("cannot draw {path}: {source}")]
    Draw {
        path: PathBuf,
        #[source]
        source: Box<dyn StdError + Send + Sync>,
    },
}

/// The family the embedded font is registered under; plotters' default family too.
const FONT: &str = "sans-serif";
/// Width of the legend strip right of each panel, px.
const LEGEND_WIDTH: u32 = 170;
const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 48;
const Y_LABEL_AREA: u32 = 78;

/// X, Y, Z (and the matching rotation/velocity components) in red, green, blue.
const AXIS_COLORS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];
/// One distinguishable colour per feature (the "tab10" palette).
const FEATURE_COLORS: [RGBColor; MAX_FEATURES] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const GRID_COLOR: RGBColor = RGBColor(232, 232, 232);
/// Dark grey, so that pure black stays reserved for the image border and the markers.
const AXIS_LINE_COLOR: RGBColor = RGBColor(90, 90, 90);
const PATH_COLOR: RGBColor = RGBColor(31, 119, 180);
const START_COLOR: RGBColor = RGBColor(44, 160, 44);
const END_COLOR: RGBColor = RGBColor(214, 39, 40);

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Writes the five figures (`pose_errors.png`, `image_errors.png`,
/// `image_trajectories.png`, `camera_path.png`, `velocity.png`) into `dir`, creating it if needed, and
/// returns their paths.
pub fn write_plots(
    dir: &Path,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> Result<Vec<PathBuf>, PlotError> {
    if rows.is_empty() {
        return Err(PlotError::EmptyTrace);
    }
    if let Some((row, r)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| r.feature_count > MAX_FEATURES)
    {
        return Err(PlotError::TooManyFeatures {
            row,
            count: r.feature_count,
            max: MAX_FEATURES,
        });
    }
    register_embedded_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;

    let mut written = Vec::with_capacity(FIGURES.len());
    for figure in FIGURES {
        let path = dir.join(figure.file_name());
        {
            let root = BitMapBackend::new(&path, figure.size()).into_drawing_area();
            figure
                .draw(&root, rows, meta)
                .and_then(|()| root.present())
                .map_err(|e| PlotError::Draw {
                    path: path.clone(),
                    source: Box::new(e),
                })?;
        }
        written.push(path);
    }
    Ok(written)
}

/// One labelled line of a comparison figure: (t, value) or (x, y) points; NaN breaks it.
#[derive(Clone, Debug, Default)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// One time-series panel of a comparison figure.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub caption: String,
    pub y_desc: String,
    pub series: Vec<Series>,
}

/// Colour of the `k`-th series of a comparison figure.
fn series_color(k: usize) -> RGBColor {
    FEATURE_COLORS[k % FEATURE_COLORS.len()]
}

fn curves_of(series: &[Series]) -> Vec<Curve> {
    series
        .iter()
        .enumerate()
        .map(|(k, s)| Curve {
            label: s.label.clone(),
            color: series_color(k),
            points: s.points.clone(),
        })
        .collect()
}

/// Draws `figure` into the PNG at `path` (created with its folder), mapping errors to
/// [`PlotError::Draw`].
fn write_png<'p>(
    path: &'p Path,
    size: (u32, u32),
    figure: impl FnOnce(&DrawingArea<BitMapBackend<'p>, Shift>) -> DrawResult<BitMapBackend<'p>>,
) -> Result<PathBuf, PlotError> {
    register_embedded_font()?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let root = BitMapBackend::new(path, size).into_drawing_area();
    figure(&root)
        .and_then(|()| root.present())
        .map_err(|e| PlotError::Draw {
            path: path.to_path_buf(),
            source: Box::new(e),
        })?;
    Ok(path.to_path_buf())
}

/// A figure of time-series panels stacked vertically, one colour per series (the same
/// colour for the same series index in every panel): e.g. the error of several runs
/// (`vservo demo`: one line per law).
pub fn write_time_series(path: &Path, title: &str, panels: &[Panel]) -> Result<PathBuf, PlotError> {
    let times = panels
        .iter()
        .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
    let Some(t_range) = value_bounds(times) else {
        return Err(PlotError::EmptyTrace);
    };
    let height = 120 + 360 * panels.len() as u32;
    write_png(path, (1100, height), |root| {
        root.fill(&WHITE)?;
        let body = root
            .margin(8, 0, 0, 0)
            .titled(title, (FONT, 26).into_font().style(FontStyle::Bold))?;
        let areas = body.split_evenly((panels.len().max(1), 1));
        for (area, panel) in areas.iter().zip(panels) {
            draw_time_panel_over(
                area,
                &panel.caption,
                &panel.y_desc,
                t_range,
                &curves_of(&panel.series),
            )?;
        }
        Ok(())
    })
}

/// Three views (X–Y, X–Z, Y–Z, equal scales) of several 3-D paths (cm), one colour per
/// path, each with its start ring and end dot.
pub fn write_paths(
    path: &Path,
    title: &str,
    paths: &[(String, Vec<[f64; 3]>)],
) -> Result<PathBuf, PlotError> {
    if paths.iter().all(|(_, points)| points.is_empty()) {
        return Err(PlotError::EmptyTrace);
    }
    write_png(path, (1500, 620), |root| {
        root.fill(&WHITE)?;
        let body = root
            .margin(8, 0, 0, 0)
            .titled(title, (FONT, 26).into_font().style(FontStyle::Bold))?;
        let (panels_area, legend) = split_legend(&body);
        let panels = panels_area.split_evenly((1, 3));
        let views = [
            ("top view (X–Y)", "X (cm)", "Y (cm)", 0, 1),
            ("side view (X–Z)", "X (cm)", "Z (cm)", 0, 2),
            ("front view (Y–Z)", "Y (cm)", "Z (cm)", 1, 2),
        ];
        for (panel, (caption, x_desc, y_desc, a, b)) in panels.iter().zip(views) {
            let projected: Vec<Vec<(f64, f64)>> = paths
                .iter()
                .map(|(_, points)| points.iter().map(|p| (p[a], p[b])).collect())
                .collect();
            let all: Vec<(f64, f64)> = projected.iter().flatten().copied().collect();
            let (x_data, y_data) = path_bounds(&all).unwrap_or(((-1.0, 1.0), (-1.0, 1.0)));
            let span = (x_data.1 - x_data.0).max(y_data.1 - y_data.0).max(1.0);
            let pad = 0.08 * span;
            let plot_area = panel.titled(caption, (FONT, 20))?;
            let mut chart = equal_axes_chart(
                &plot_area,
                (
                    (x_data.0 - pad, x_data.1 + pad),
                    (y_data.0 - pad, y_data.1 + pad),
                ),
                (x_desc, y_desc),
                |y| y,
            )?;
            for (k, points) in projected.iter().enumerate() {
                let color = series_color(k);
                draw_runs(&mut chart, points, color.stroke_width(2))?;
                if let Some(&start) = points.iter().find(|p| is_finite(**p)) {
                    chart.draw_series(std::iter::once(Circle::new(
                        start,
                        7,
                        color.stroke_width(3),
                    )))?;
                }
                if let Some(&end) = points.iter().rev().find(|p| is_finite(**p)) {
                    chart.draw_series(std::iter::once(Circle::new(end, 5, color.filled())))?;
                }
            }
        }
        let mut entries: Vec<(String, Mark)> = paths
            .iter()
            .enumerate()
            .map(|(k, (label, _))| (label.clone(), Mark::Line(series_color(k))))
            .collect();
        entries.push(("start".into(), Mark::Ring(AXIS_LINE_COLOR)));
        entries.push(("end".into(), Mark::Dot(AXIS_LINE_COLOR)));
        draw_legend(&legend, &entries)
    })
}

/// The figures, in the order [`write_plots`] writes them.
#[derive(Clone, Copy, Debug)]
enum Figure {
    PoseErrors,
    ImageErrors,
    ImageTrajectories,
    CameraPath,
    Velocity,
}

const FIGURES: [Figure; 5] = [
    Figure::PoseErrors,
    Figure::ImageErrors,
    Figure::ImageTrajectories,
    Figure::CameraPath,
    Figure::Velocity,
];

impl Figure {
    fn file_name(self) -> &'static str {
        match self {
            Figure::PoseErrors => "pose_errors.png",
            Figure::ImageErrors => "image_errors.png",
            Figure::ImageTrajectories => "image_trajectories.png",
            Figure::CameraPath => "camera_path.png",
            Figure::Velocity => "velocity.png",
        }
    }

    /// Width and height in pixels.
    fn size(self) -> (u32, u32) {
        match self {
            Figure::PoseErrors | Figure::Velocity => (1100, 820),
            Figure::ImageErrors => (1100, 1080),
            Figure::ImageTrajectories => (1000, 880),
            Figure::CameraPath => (1500, 620),
        }
    }

    fn draw<DB: DrawingBackend>(
        self,
        root: &DrawingArea<DB, Shift>,
        rows: &[TraceRow],
        meta: &PlotMeta,
    ) -> DrawResult<DB> {
        match self {
            Figure::PoseErrors => draw_pose_errors(root, rows, meta),
            Figure::ImageErrors => draw_image_errors(root, rows, meta),
            Figure::ImageTrajectories => draw_image_trajectories(root, rows, meta),
            Figure::CameraPath => draw_camera_path(root, rows, meta),
            Figure::Velocity => draw_velocity(root, rows, meta),
        }
    }
}

/// Registers DejaVu Sans (regular and bold) as [`FONT`] once per process.
fn register_embedded_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        let regular =
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let bold = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
        regular.is_ok() && bold.is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// One plotted line: its legend label, colour and (x, y) points (NaN breaks the line).
struct Curve {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// How a legend entry is drawn.
#[derive(Clone, Copy)]
enum Mark {
    Line(RGBColor),
    Ring(RGBColor),
    Dot(RGBColor),
    Cross(RGBColor),
}

fn figure_title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    meta: &PlotMeta,
    what: &str,
) -> Result<DrawingArea<DB, Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let title = format!("{} — {}: {what}", meta.title, meta.law);
    root.margin(8, 0, 0, 0)
        .titled(&title, (FONT, 26).into_font().style(FontStyle::Bold))
}

fn time_curves(
    rows: &[TraceRow],
    labels: &[&str],
    colors: &[RGBColor],
    value: impl Fn(&TraceRow, usize) -> f64,
) -> Vec<Curve> {
    labels
        .iter()
        .zip(colors)
        .enumerate()
        .map(|(k, (label, &color))| Curve {
            label: (*label).to_string(),
            color,
            points: rows.iter().map(|r| (r.t, value(r, k))).collect(),
        })
        .collect()
}

fn draw_pose_errors<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> DrawResult<DB> {
    let body = figure_title(root, meta, "relative-pose errors")?;
    let panels = body.split_evenly((2, 1));
    let translation = time_curves(rows, &["X", "Y", "Z"], &AXIS_COLORS, |r, k| r.pose_error[k]);
    let rotation = time_curves(rows, &["θx", "θy", "θz"], &AXIS_COLORS, |r, k| {
        r.pose_error[3 + k]
    });
    draw_time_panel(
        &panels[0],
        "translation error",
        "error (cm)",
        rows,
        &translation,
    )?;
    draw_time_panel(
        &panels[1],
        "rotation error (θu)",
        "error (rad)",
        rows,
        &rotation,
    )
}

fn draw_image_errors<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> DrawResult<DB> {
    let body = figure_title(root, meta, "image errors")?;
    let panels = body.split_evenly((3, 1));
    let count = feature_count(rows);
    let labels: Vec<String> = (1..=count).map(|i| format!("feature {i}")).collect();
    let labels: Vec<&str> = labels.iter().map(String::as_str).collect();
    let error = |axis: usize| {
        move |r: &TraceRow, i: usize| feature_at(r, i)[axis] - meta.goal_features[i][axis]
    };
    let u_errors = time_curves(rows, &labels, &FEATURE_COLORS, error(0));
    let v_errors = time_curves(rows, &labels, &FEATURE_COLORS, error(1));
    let rms = time_curves(rows, &["pixel RMS"], &[BLACK], |r, _| r.pixel_rms);
    draw_time_panel(&panels[0], "u − u*", "error (px)", rows, &u_errors)?;
    draw_time_panel(&panels[1], "v − v*", "error (px)", rows, &v_errors)?;
    draw_time_panel(
        &panels[2],
        "pixel RMS error (noise-free)",
        "RMS (px)",
        rows,
        &rms,
    )
}

fn draw_velocity<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> DrawResult<DB> {
    let body = figure_title(root, meta, "commanded camera velocity (camera frame)")?;
    let panels = body.split_evenly((2, 1));
    let linear = time_curves(rows, &["vx", "vy", "vz"], &AXIS_COLORS, |r, k| r.screw[k]);
    let angular = time_curves(rows, &["ωx", "ωy", "ωz"], &AXIS_COLORS, |r, k| {
        r.screw[3 + k]
    });
    draw_time_panel(
        &panels[0],
        "translational velocity",
        "v (cm/s)",
        rows,
        &linear,
    )?;
    draw_time_panel(&panels[1], "angular velocity", "ω (rad/s)", rows, &angular)
}

fn draw_image_trajectories<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> DrawResult<DB> {
    let [width, height] = meta.resolution;
    let what = format!("feature trajectories in the {width}×{height} image");
    let body = figure_title(root, meta, &what)?;
    let (panel, legend) = split_legend(&body);
    let count = feature_count(rows);
    let [width, height] = meta.resolution.map(f64::from);
    // The chart's y is −v so that v grows downwards, as in the image.
    let paths: Vec<Vec<(f64, f64)>> = (0..count)
        .map(|i| {
            rows.iter()
                .map(|r| {
                    let [u, v] = feature_at(r, i);
                    (u, -v)
                })
                .collect()
        })
        .collect();
    let goals: Vec<(f64, f64)> = meta.goal_features[..count]
        .iter()
        .map(|g| (g[0], -g[1]))
        .collect();
    let all_points = paths.iter().flatten().chain(&goals).copied();
    let (x_data, y_data) = bounds_with(all_points, ((0.0, width), (-height, 0.0)));
    let pad = 0.04 * width.max(height);
    let x_data = (x_data.0 - pad, x_data.1 + pad);
    let y_data = (y_data.0 - pad, y_data.1 + pad);

    let plot_area = panel.titled("image plane (u right, v down)", (FONT, 20))?;
    let mut chart = equal_axes_chart(&plot_area, (x_data, y_data), ("u (px)", "v (px)"), |y| -y)?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(0.0, 0.0), (width, -height)],
        BLACK.stroke_width(2),
    )))?;
    for (i, path) in paths.iter().enumerate() {
        let color = FEATURE_COLORS[i];
        draw_runs(&mut chart, path, color.stroke_width(2))?;
        if let Some(&start) = path.iter().find(|p| is_finite(**p)) {
            chart.draw_series(std::iter::once(Circle::new(
                start,
                7,
                color.stroke_width(2),
            )))?;
        }
        if let Some(&end) = path.iter().rev().find(|p| is_finite(**p)) {
            chart.draw_series(std::iter::once(Circle::new(end, 4, color.filled())))?;
        }
        chart.draw_series(std::iter::once(Cross::new(
            goals[i],
            7,
            BLACK.stroke_width(2),
        )))?;
    }

    let mut entries: Vec<(String, Mark)> = (0..count)
        .map(|i| (format!("feature {}", i + 1), Mark::Line(FEATURE_COLORS[i])))
        .collect();
    entries.push(("start".into(), Mark::Ring(BLACK)));
    entries.push(("end".into(), Mark::Dot(BLACK)));
    entries.push(("goal (u*, v*)".into(), Mark::Cross(BLACK)));
    entries.push(("image border".into(), Mark::Line(BLACK)));
    draw_legend(&legend, &entries)
}

fn draw_camera_path<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    meta: &PlotMeta,
) -> DrawResult<DB> {
    let body = figure_title(root, meta, "camera origin in the world frame")?;
    let (panels_area, legend) = split_legend(&body);
    let panels = panels_area.split_evenly((1, 3));
    let views = [
        ("top view (X–Y)", "X (cm)", "Y (cm)", 0, 1),
        ("side view (X–Z)", "X (cm)", "Z (cm)", 0, 2),
        ("front view (Y–Z)", "Y (cm)", "Z (cm)", 1, 2),
    ];
    for (panel, (caption, x_desc, y_desc, a, b)) in panels.iter().zip(views) {
        let path: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.camera_position[a], r.camera_position[b]))
            .collect();
        // Centre on the path alone, with room for the markers.
        let (x_data, y_data) = path_bounds(&path).unwrap_or(((-1.0, 1.0), (-1.0, 1.0)));
        let span = (x_data.1 - x_data.0).max(y_data.1 - y_data.0).max(1.0);
        let pad = 0.08 * span;
        let plot_area = panel.titled(caption, (FONT, 20))?;
        let mut chart = equal_axes_chart(
            &plot_area,
            (
                (x_data.0 - pad, x_data.1 + pad),
                (y_data.0 - pad, y_data.1 + pad),
            ),
            (x_desc, y_desc),
            |y| y,
        )?;
        draw_runs(&mut chart, &path, PATH_COLOR.stroke_width(2))?;
        if let Some(&start) = path.iter().find(|p| is_finite(**p)) {
            chart.draw_series(std::iter::once(Circle::new(
                start,
                7,
                START_COLOR.stroke_width(3),
            )))?;
        }
        if let Some(&end) = path.iter().rev().find(|p| is_finite(**p)) {
            chart.draw_series(std::iter::once(Circle::new(end, 5, END_COLOR.filled())))?;
        }
    }
    draw_legend(
        &legend,
        &[
            ("camera path".into(), Mark::Line(PATH_COLOR)),
            ("start".into(), Mark::Ring(START_COLOR)),
            ("end".into(), Mark::Dot(END_COLOR)),
        ],
    )
}

/// A time-series panel: caption, zero line, one line per curve, legend strip on the right.
fn draw_time_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    rows: &[TraceRow],
    curves: &[Curve],
) -> DrawResult<DB> {
    let t_range = value_bounds(rows.iter().map(|r| r.t)).unwrap_or((0.0, 1.0));
    draw_time_panel_over(area, caption, y_desc, t_range, curves)
}

/// [`draw_time_panel`] over an explicit time range (curves that do not come from a trace).
fn draw_time_panel_over<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    t_range: (f64, f64),
    curves: &[Curve],
) -> DrawResult<DB> {
    let (chart_area, legend) = split_legend(area);
    let (t0, t1) = padded_if_flat(t_range);
    let values = curves.iter().flat_map(|c| c.points.iter().map(|p| p.1));
    let (lo, hi) = value_bounds(values.chain([0.0])).unwrap_or((-1.0, 1.0));
    let (lo, hi) = padded_if_flat((lo, hi));
    let pad = 0.06 * (hi - lo);

    let mut chart = ChartBuilder::on(&chart_area)
        .caption(caption, (FONT, 20))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))?;
    let (t_span, y_span) = (t1 - t0, hi - lo + 2.0 * pad);
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .axis_style(AXIS_LINE_COLOR)
        .light_line_style(WHITE)
        .bold_line_style(GRID_COLOR)
        .x_label_formatter(&|t| tick_label(*t, t_span))
        .y_label_formatter(&|y| tick_label(*y, y_span))
        .draw()?;
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(t0, 0.0), (t1, 0.0)],
        BLACK.mix(0.5).stroke_width(1),
    )))?;
    for curve in curves {
        draw_runs(&mut chart, &curve.points, curve.color.stroke_width(2))?;
    }
    let entries: Vec<(String, Mark)> = curves
        .iter()
        .map(|c| (c.label.clone(), Mark::Line(c.color)))
        .collect();
    draw_legend(&legend, &entries)
}

/// A chart on `area` whose x and y scales are equal (1 cm or 1 px is as long on both
/// axes): the data ranges are widened to the plotting area's aspect ratio.
fn equal_axes_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    (x_data, y_data): ((f64, f64), (f64, f64)),
    (x_desc, y_desc): (&str, &str),
    y_label_value: impl Fn(f64) -> f64,
) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let (width, height) = area.dim_in_pixel();
    let plot_w = f64::from(width.saturating_sub(Y_LABEL_AREA + 2 * MARGIN).max(1));
    let plot_h = f64::from(height.saturating_sub(X_LABEL_AREA + 2 * MARGIN).max(1));
    let (x_range, y_range) = equal_scale_ranges(x_data, y_data, plot_w, plot_h);
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)?;
    let y_span = y_range.1 - y_range.0;
    let x_span = x_range.1 - x_range.0;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .axis_style(AXIS_LINE_COLOR)
        .light_line_style(WHITE)
        .bold_line_style(GRID_COLOR)
        .x_label_formatter(&|x| tick_label(*x, x_span))
        .y_label_formatter(&|y| tick_label(y_label_value(*y), y_span))
        .draw()?;
    Ok(chart)
}

/// Splits off the legend strip on the right.
fn split_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let width = area.dim_in_pixel().0;
    area.split_horizontally(width.saturating_sub(LEGEND_WIDTH) as i32)
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Mark)],
) -> DrawResult<DB> {
    let row_height = 26;
    let top = 50;
    for (k, (label, mark)) in entries.iter().enumerate() {
        let y = top + row_height * k as i32;
        let centre = (24, y);
        match *mark {
            Mark::Line(color) => area.draw(&PathElement::new(
                vec![(8, y), (40, y)],
                color.stroke_width(3),
            ))?,
            Mark::Ring(color) => area.draw(&Circle::new(centre, 7, color.stroke_width(2)))?,
            Mark::Dot(color) => area.draw(&Circle::new(centre, 5, color.filled()))?,
            Mark::Cross(color) => area.draw(&Cross::new(centre, 7, color.stroke_width(2)))?,
        }
        area.draw(&Text::new(
            label.clone(),
            (48, y),
            TextStyle::from((FONT, 17).into_font()).pos(Pos::new(HPos::Left, VPos::Center)),
        ))?;
    }
    Ok(())
}

/// Draws `points` as lines broken at non-finite values; lone points become dots.
fn draw_runs<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    points: &[(f64, f64)],
    style: ShapeStyle,
) -> DrawResult<DB> {
    for run in points.split(|p| !is_finite(*p)) {
        match run {
            [] => {}
            [single] => {
                chart.draw_series(std::iter::once(Circle::new(*single, 2, style.filled())))?;
            }
            _ => {
                chart.draw_series(std::iter::once(PathElement::new(run.to_vec(), style)))?;
            }
        }
    }
    Ok(())
}

fn is_finite((x, y): (f64, f64)) -> bool {
    x.is_finite() && y.is_finite()
}

fn feature_count(rows: &[TraceRow]) -> usize {
    rows.iter()
        .map(|r| r.feature_count)
        .max()
        .unwrap_or(0)
        .min(MAX_FEATURES)
}

/// Feature `i` of a row, NaN when the row has fewer features.
fn feature_at(row: &TraceRow, i: usize) -> [f64; 2] {
    if i < row.feature_count.min(MAX_FEATURES) {
        row.features[i]
    } else {
        [f64::NAN; 2]
    }
}

/// Smallest and largest finite value, if any.
fn value_bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Bounds of the finite points, if any.
fn path_bounds(points: &[(f64, f64)]) -> Option<((f64, f64), (f64, f64))> {
    let finite = || points.iter().copied().filter(|p| is_finite(*p));
    Some((
        value_bounds(finite().map(|p| p.0))?,
        value_bounds(finite().map(|p| p.1))?,
    ))
}

/// The union of `base` with the finite points' bounds.
fn bounds_with(
    points: impl Iterator<Item = (f64, f64)>,
    base: ((f64, f64), (f64, f64)),
) -> ((f64, f64), (f64, f64)) {
    points
        .filter(|p| is_finite(*p))
        .fold(base, |((x0, x1), (y0, y1)), (x, y)| {
            ((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y)))
        })
}

/// Widens a zero-width range so that the axis still has a scale.
fn padded_if_flat((lo, hi): (f64, f64)) -> (f64, f64) {
    if hi - lo > 1e-12 * hi.abs().max(lo.abs()).max(1e-300) {
        (lo, hi)
    } else {
        let half = (lo.abs() * 0.1).max(1e-3);
        (lo - half, hi + half)
    }
}

/// Ranges that cover the data, centred on it, with one data unit the same length in
/// pixels on both axes of a `plot_w` × `plot_h` plotting area.
fn equal_scale_ranges(
    x: (f64, f64),
    y: (f64, f64),
    plot_w: f64,
    plot_h: f64,
) -> ((f64, f64), (f64, f64)) {
    let scale = ((x.1 - x.0) / plot_w).max((y.1 - y.0) / plot_h);
    let centred = |(lo, hi): (f64, f64), pixels: f64| {
        let mid = 0.5 * (lo + hi);
        let half = 0.5 * scale * pixels;
        (mid - half, mid + half)
    };
    (centred(x, plot_w), centred(y, plot_h))
}

/// A tick label: rounded well below the tick spacing (which hides float noise such as
/// 0.30000000000000004), trailing zeros dropped, never "-0".
fn tick_label(value: f64, span: f64) -> String {
    let decimals = (4.0 - span.abs().max(1e-12).log10().floor()).clamp(0.0, 12.0) as usize;
    let text = format!("{value:.decimals$}");
    let text = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.')
    } else {
        &text
    };
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    const FEATURES: usize = 5;

    fn goal_features() -> [[f64; 2]; MAX_FEATURES] {
        let mut goal = [[f64::NAN; 2]; MAX_FEATURES];
        let pattern = [
            [30.0, 30.0],
            [98.0, 30.0],
            [30.0, 98.0],
            [98.0, 98.0],
            [64.0, 60.0],
        ];
        goal[..FEATURES].copy_from_slice(&pattern);
        goal
    }

    /// Errors that decay like a servo converging, with feature 3 lost for 0.4–0.6 s.
    fn synthetic_trace() -> Vec<TraceRow> {
        let goal = goal_features();
        (0..=200)
            .map(|k| {
                let t = k as f64 * 0.01;
                let decay = (-4.0 * t).exp();
                let mut features = [[f64::NAN; 2]; MAX_FEATURES];
                for (i, f) in features.iter_mut().take(FEATURES).enumerate() {
                    let angle = 0.6 * decay + i as f64;
                    *f = [
                        goal[i][0] + 25.0 * decay * angle.cos(),
                        goal[i][1] + 20.0 * decay * angle.sin(),
                    ];
                }
                if (0.4..0.6).contains(&t) {
                    features[2] = [f64::NAN; 2];
                }
                let pixel_rms = (features[..FEATURES]
                    .iter()
                    .zip(&goal)
                    .filter(|(f, _)| f[0].is_finite())
                    .map(|(f, g)| (f[0] - g[0]).powi(2) + (f[1] - g[1]).powi(2))
                    .sum::<f64>()
                    / FEATURES as f64)
                    .sqrt();
                TraceRow {
                    t,
                    pose_error: [
                        -0.5 * decay,
                        0.5 * decay,
                        -5.0 * decay,
                        0.0,
                        -0.3 * decay,
                        0.3 * decay,
                    ],
                    pixel_rms,
                    features,
                    feature_count: FEATURES,
                    screw: [
                        2.0 * decay,
                        -2.0 * decay,
                        20.0 * decay * (1.0 - decay),
                        0.0,
                        1.2 * decay,
                        -1.2 * decay,
                    ],
                    joints: [0.1 * t; crate::trace::MAX_JOINTS],
                    joint_count: 5,
                    camera_position: [
                        33.02 + 3.0 * (1.0 - decay),
                        -2.64 - 3.0 * (1.0 - decay) * (1.0 - decay),
                        30.38 + 5.0 * (1.0 - decay),
                    ],
                }
            })
            .collect()
    }

    fn meta() -> PlotMeta {
        PlotMeta {
            title: "seed-general".into(),
            law: "PBVS".into(),
            resolution: [128, 128],
            goal_features: goal_features(),
        }
    }

    struct Decoded {
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    }

    fn decode_png(path: &Path) -> Decoded {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is not a PNG",
            path.display()
        );
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buffer = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buffer).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        buffer.truncate(info.buffer_size());
        Decoded {
            width: info.width,
            height: info.height,
            rgb: buffer,
        }
    }

    fn pixel(image: &Decoded, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y * image.width + x) as usize;
        [image.rgb[i], image.rgb[i + 1], image.rgb[i + 2]]
    }

    fn count_pixels(
        image: &Decoded,
        rows: std::ops::Range<u32>,
        test: impl Fn([u8; 3]) -> bool,
    ) -> usize {
        rows.flat_map(|y| (0..image.width).map(move |x| (x, y)))
            .filter(|&(x, y)| test(pixel(image, x, y)))
            .count()
    }

    #[test]
    fn writes_five_nonblank_pngs_with_text_and_series_colours() {
        let dir = ScratchDir::new("sim-plots", "synthetic");
        let written = write_plots(&dir, &synthetic_trace(), &meta()).unwrap();
        let names: Vec<_> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "pose_errors.png",
                "image_errors.png",
                "image_trajectories.png",
                "camera_path.png",
                "velocity.png"
            ]
        );
        for (path, figure) in written.iter().zip(FIGURES) {
            let (width, height) = figure.size();
            let image = decode_png(path);
            assert_eq!((image.width, image.height), (width, height), "{path:?}");
            let total = (width * height) as usize;
            let not_white = count_pixels(&image, 0..height, |p| p != [255, 255, 255]);
            assert!(
                not_white * 100 > total,
                "{path:?}: only {not_white} of {total} pixels drawn"
            );
            // The bold title in the top band proves the embedded font rendered.
            let title_ink = count_pixels(&image, 0..30, |p| p.iter().all(|&c| c < 100));
            assert!(
                title_ink > 300,
                "{path:?}: title has {title_ink} dark pixels"
            );
        }

        let has_colour = |image: &Decoded, colour: RGBColor| {
            count_pixels(image, 0..image.height, |p| {
                p == [colour.0, colour.1, colour.2]
            }) > 50
        };
        let trajectories = decode_png(&written[2]);
        for colour in &FEATURE_COLORS[..FEATURES] {
            assert!(
                has_colour(&trajectories, *colour),
                "feature colour {colour:?} missing"
            );
        }
        let pose = decode_png(&written[0]);
        for colour in AXIS_COLORS {
            assert!(has_colour(&pose, colour), "axis colour {colour:?} missing");
        }
        if std::env::var_os("VSERVO_KEEP_TEST_PLOTS").is_some() {
            eprintln!("plots kept in {}", dir.keep().display());
        }
    }

    /// Bounding box (x0, x1, y0, y1) of the pixels equal to `colour` left of the legend.
    fn colour_box(image: &Decoded, colour: [u8; 3]) -> (u32, u32, u32, u32) {
        let plot_width = image.width - LEGEND_WIDTH;
        let mut bounds = (u32::MAX, 0, u32::MAX, 0);
        for y in 0..image.height {
            for x in 0..plot_width {
                if pixel(image, x, y) == colour {
                    bounds = (
                        bounds.0.min(x),
                        bounds.1.max(x),
                        bounds.2.min(y),
                        bounds.3.max(y),
                    );
                }
            }
        }
        assert!(bounds.0 <= bounds.1, "colour {colour:?} not drawn");
        bounds
    }

    #[test]
    fn image_plane_has_equal_axes_u_right_and_v_down() {
        let dir = ScratchDir::new("sim-plots", "border");
        let written = write_plots(&dir, &synthetic_trace(), &meta()).unwrap();
        let image = decode_png(&written[2]);
        // The border is the only long pure-black line (axes are grey; text and crosses are
        // short): find the columns and rows with many black pixels.
        let black = |x: u32, y: u32| pixel(&image, x, y) == [0, 0, 0];
        let columns: Vec<u32> = (0..image.width)
            .filter(|&x| (0..image.height).filter(|&y| black(x, y)).count() > 300)
            .collect();
        let rows: Vec<u32> = (0..image.height)
            .filter(|&y| (0..image.width).filter(|&x| black(x, y)).count() > 300)
            .collect();
        let (left, right) = (columns[0], *columns.last().unwrap());
        let (top, bottom) = (rows[0], *rows.last().unwrap());
        let (w, h) = (right - left, bottom - top);
        assert!(w > 400, "border only {w} px wide");
        assert!(w.abs_diff(h) <= 3, "border is {w} × {h} px: axes not equal");

        // Where a feature's path lies on screen, as a fraction of the border (0..1).
        let centre = |colour: RGBColor| {
            let (x0, x1, y0, y1) = colour_box(&image, [colour.0, colour.1, colour.2]);
            (
                (f64::from(x0 + x1) / 2.0 - f64::from(left)) / f64::from(w),
                (f64::from(y0 + y1) / 2.0 - f64::from(top)) / f64::from(h),
            )
        };
        // Feature 1 converges to (30, 30) px: top left. Feature 4 to (98, 98): bottom right.
        let (x1, y1) = centre(FEATURE_COLORS[0]);
        let (x4, y4) = centre(FEATURE_COLORS[3]);
        assert!(x1 < 0.5 && y1 < 0.5, "feature 1 drawn at {x1:.2}, {y1:.2}");
        assert!(x4 > 0.5 && y4 > 0.5, "feature 4 drawn at {x4:.2}, {y4:.2}");
        // Feature 1's path ends at its goal u = 30 px: its leftmost pixel checks the scale.
        let goal_1_x = f64::from(left) + 30.0 / 128.0 * f64::from(w);
        assert!(
            (f64::from(
                colour_box(
                    &image,
                    [
                        FEATURE_COLORS[0].0,
                        FEATURE_COLORS[0].1,
                        FEATURE_COLORS[0].2
                    ]
                )
                .0
            ) - goal_1_x)
                .abs()
                < 12.0,
            "feature 1's path does not start near u = 30 px"
        );
    }

    #[test]
    fn degenerate_traces_still_plot() {
        // One row, a stationary camera, no feature ever in view, NaN screw.
        let mut row = synthetic_trace().remove(0);
        row.features = [[f64::NAN; 2]; MAX_FEATURES];
        row.pixel_rms = f64::NAN;
        row.screw = [f64::NAN; 6];
        let dir = ScratchDir::new("sim-plots", "degenerate");
        let written = write_plots(&dir, &[row.clone()], &meta()).unwrap();
        assert_eq!(written.len(), 5);
        let still: Vec<TraceRow> = (0..50)
            .map(|k| TraceRow {
                t: k as f64 * 0.02,
                ..row.clone()
            })
            .collect();
        for path in write_plots(&dir, &still, &meta()).unwrap() {
            decode_png(&path);
        }
    }

    #[test]
    fn too_many_features_is_an_error() {
        let mut rows = synthetic_trace();
        rows[7].feature_count = MAX_FEATURES + 1;
        let err =
            write_plots(&ScratchDir::new("sim-plots", "too-many"), &rows, &meta()).unwrap_err();
        assert!(
            matches!(err, PlotError::TooManyFeatures { row: 7, .. }),
            "{err}"
        );
    }

    #[test]
    fn empty_trace_is_an_error() {
        let err = write_plots(&ScratchDir::new("sim-plots", "empty"), &[], &meta()).unwrap_err();
        assert!(matches!(err, PlotError::EmptyTrace));
    }

    #[test]
    fn unwritable_directory_names_the_path() {
        let dir = ScratchDir::new("sim-plots", "unwritable");
        let blocker = dir.join("a-file");
        std::fs::write(&blocker, b"x").unwrap();
        let target = blocker.join("plots");
        let err = write_plots(&target, &synthetic_trace(), &meta()).unwrap_err();
        assert!(matches!(err, PlotError::CreateDir { .. }), "{err}");
        assert!(err.to_string().contains(&*target.to_string_lossy()));
    }

    #[test]
    fn comparison_figures_draw_one_colour_per_series() {
        let dir = ScratchDir::new("sim-plots", "comparison");
        let decay = |rate: f64| Series {
            label: format!("rate {rate}"),
            points: (0..200)
                .map(|k| {
                    let t = k as f64 * 0.01;
                    (t, (-rate * t).exp())
                })
                .collect(),
        };
        let panel = Panel {
            caption: "error".into(),
            y_desc: "cm".into(),
            series: vec![decay(2.0), decay(5.0)],
        };
        let errors =
            write_time_series(&dir.join("errors.png"), "two runs", &[panel.clone(), panel])
                .unwrap();
        let image = decode_png(&errors);
        assert_eq!((image.width, image.height), (1100, 120 + 2 * 360));
        let path = |dz: f64| -> Vec<[f64; 3]> {
            (0..50)
                .map(|k| [k as f64 * 0.1, 0.0, -30.0 - dz * k as f64])
                .collect()
        };
        let paths = write_paths(
            &dir.join("paths.png"),
            "two paths",
            &[("a".into(), path(0.1)), ("b".into(), path(0.2))],
        )
        .unwrap();
        for file in [&errors, &paths] {
            let image = decode_png(file);
            for k in 0..2 {
                let c = series_color(k);
                let drawn = count_pixels(&image, 0..image.height, |p| p == [c.0, c.1, c.2]);
                assert!(drawn > 50, "{file:?}: series {k} has {drawn} pixels");
            }
        }
        assert!(matches!(
            write_time_series(&dir.join("none.png"), "empty", &[]),
            Err(PlotError::EmptyTrace)
        ));
    }

    #[test]
    fn equal_scale_ranges_match_the_pixel_aspect() {
        let (x, y) = equal_scale_ranges((0.0, 10.0), (0.0, 2.0), 400.0, 200.0);
        assert!(((x.1 - x.0) / 400.0 - (y.1 - y.0) / 200.0).abs() < 1e-12);
        assert_eq!(x, (0.0, 10.0));
        assert!((y.0 + 1.5).abs() < 1e-12 && (y.1 - 3.5).abs() < 1e-12);
    }

    #[test]
    fn tick_labels_fit_the_span() {
        assert_eq!(tick_label(-0.000001, 128.0), "0");
        assert_eq!(tick_label(64.0, 128.0), "64");
        assert_eq!(tick_label(0.25, 1.0), "0.25");
        assert_eq!(tick_label(0.1 + 0.2, 1.0), "0.3");
        assert_eq!(tick_label(-2.5, 10.0), "-2.5");
        assert_eq!(tick_label(33.5, 3.5), "33.5");
    }
}
