//! Figures of the experiments (SVG and PNG) with plotters: error against step (Fig. 5b), per
//! component errors (Fig. 8c), paths in the image (Fig. 6) and in 3-D (Fig. 5a).

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use visor_core::eval::ExperimentResult;

static FONT: Once = Once::new();

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (no system fonts needed).
fn font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

const COLORS: [RGBColor; 10] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(127, 127, 127),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Renders the same drawing to `base.svg` and `base.png`; call it through [`both!`], which writes
/// the drawing once for the two backends' types.
fn both(
    base: &Path,
    size: (u32, u32),
    draw_svg: &dyn Fn(&DrawingArea<SVGBackend<'_>, Shift>) -> anyhow::Result<()>,
    draw_png: &dyn Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<PathBuf>> {
    font();
    let svg = base.with_extension("svg");
    let png = base.with_extension("png");
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw_svg(&root)?;
        root.present()
            .with_context(|| format!("writing {}", svg.display()))?;
    }
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw_png(&root)?;
        root.present()
            .with_context(|| format!("writing {}", png.display()))?;
    }
    Ok(vec![svg, png])
}

macro_rules! both {
    ($base:expr, $size:expr, |$a:ident| $body:expr) => {
        both($base, $size, &|$a| $body, &|$a| $body)
    };
}

/// The three component-error panels (u, v, depth) stacked in one area.
fn components<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &ExperimentResult,
    title: &str,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let comps = [
        (0, "u − u* (px)"),
        (1, "v − v* (px)"),
        (2, "depth − depth* (mm)"),
    ];
    for (part, (c, label)) in root.split_evenly((3, 1)).iter().zip(comps) {
        lines(
            part,
            if c == 0 { title } else { "" },
            label,
            &error_series(r, Some(c)),
            "step",
        )?;
    }
    Ok(())
}

/// One line per series on shared axes.
fn lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    ylabel: &str,
    series: &[(String, Vec<(f64, f64)>)],
    xlabel: &str,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (_, pts) in series {
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1.max(x0 + 1e-9), (y0 - pad)..(y1 + pad))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc(ylabel)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let style = if name == "target" {
            ShapeStyle::from(&BLACK).stroke_width(2)
        } else {
            c.stroke_width(2)
        };
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

fn error_series(r: &ExperimentResult, comp: Option<usize>) -> Vec<(String, Vec<(f64, f64)>)> {
    r.controllers
        .iter()
        .map(|c| {
            let tr = &c.traces[0];
            let pts = tr
                .features
                .iter()
                .zip(&tr.targets)
                .enumerate()
                .map(|(k, (f, t))| {
                    let e = match comp {
                        Some(i) => f[i] - t[i],
                        None => {
                            ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2) + (f[2] - t[2]).powi(2))
                                .sqrt()
                        }
                    };
                    ((k + 1) as f64, e)
                })
                .collect();
            (c.controller.clone(), pts)
        })
        .collect()
}

/// Writes every figure of one experiment into `dir`; returns the files.
pub fn experiment_figures(r: &ExperimentResult, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = visor_core::study::figure_stem(&r.experiment);
    let mut files = Vec::new();
    if r.controllers.is_empty() || r.controllers.iter().any(|c| c.traces.is_empty()) {
        return Ok(files);
    }
    let title = format!(
        "{} on {}: feature error (first episode)",
        r.experiment, r.arm
    );
    let ser = error_series(r, None);
    files.extend(both!(
        &dir.join(format!("{name}_error")),
        (900, 500),
        |a| lines(a, &title, "‖f − f*‖ (px, mm)", &ser, "step")
    )?);
    let ctitle = format!("{} on {}: component errors", r.experiment, r.arm);
    files.extend(both!(
        &dir.join(format!("{name}_components")),
        (900, 900),
        |a| components(a, r, &ctitle)
    )?);
    // Image-plane paths (v down, as in the image).
    let mut img: Vec<(String, Vec<(f64, f64)>)> = vec![(
        "target".into(),
        r.controllers[0].traces[0]
            .targets
            .iter()
            .map(|t| (t[0], -t[1]))
            .collect(),
    )];
    for c in &r.controllers {
        img.push((
            c.controller.clone(),
            c.traces[0].features.iter().map(|f| (f[0], -f[1])).collect(),
        ));
    }
    let ititle = format!("{} on {}: image path (u, −v)", r.experiment, r.arm);
    files.extend(both!(
        &dir.join(format!("{name}_image")),
        (800, 700),
        |a| lines(a, &ititle, "−v (px)", &img, "u (px)")
    )?);
    // 3-D paths.
    let ttitle = format!("{} on {}: target vs achieved path (m)", r.experiment, r.arm);
    files.extend(both!(&dir.join(format!("{name}_3d")), (800, 700), |a| {
        path3d(a, r, &ttitle)
    })?);
    Ok(files)
}

fn path3d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    r: &ExperimentResult,
    title: &str,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let tr0 = &r.controllers[0].traces[0];
    let mut all: Vec<&nalgebra::Vector3<f64>> = tr0.target_points.iter().collect();
    for c in &r.controllers {
        all.extend(c.traces[0].tool_points.iter());
    }
    let range = |i: usize| {
        let lo = all.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|p| p[i]).fold(f64::NEG_INFINITY, f64::max);
        lo - 0.01..hi + 0.01
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .build_cartesian_3d(range(0), range(2), range(1))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    chart.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.8;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let tstyle = ShapeStyle::from(&BLACK).stroke_width(2);
    chart
        .draw_series(LineSeries::new(
            tr0.target_points.iter().map(|p| (p.x, p.z, p.y)),
            tstyle,
        ))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?
        .label("target")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], tstyle));
    for (i, c) in r.controllers.iter().enumerate() {
        let style = COLORS[i % COLORS.len()].stroke_width(2);
        chart
            .draw_series(LineSeries::new(
                c.traces[0].tool_points.iter().map(|p| (p.x, p.z, p.y)),
                style,
            ))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .label(c.controller.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

/// A plain line chart (one line per series) to `base.svg` and `base.png`.
pub fn line_figure(
    base: &Path,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> anyhow::Result<Vec<PathBuf>> {
    if let Some(dir) = base.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    both!(base, (900, 520), |root| lines(
        root, title, ylabel, series, xlabel
    ))
}
