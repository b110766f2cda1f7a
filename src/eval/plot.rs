//! SVG plots of an evaluation (plotters' SVG backend only: it needs no font files; its bitmap
//! backend would need a TTF on the machine to draw text, so there is no PNG).
//!
//! `--plot DIR` writes `DIR/trajectory_xy.svg` (truth and estimate seen from above, E/N) and
//! `DIR/errors_vs_distance.svg` (APE translation and yaw error against distance travelled);
//! `--plot FILE.svg` writes both panels stacked into that one file.

use crate::eval::evaluate::Evaluation;
use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// More points than this per series make SVGs of megabytes and show nothing more.
const MAX_PLOT_POINTS: usize = 4000;

const TRUTH_COLOR: RGBColor = RGBColor(40, 40, 40);
const EST_COLOR: RGBColor = RGBColor(214, 39, 40);
const YAW_COLOR: RGBColor = RGBColor(31, 119, 180);

/// Writes the plots; returns the files written.
pub fn write_plots(ev: &Evaluation, target: &Path) -> Result<Vec<PathBuf>> {
    let is_file = target
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    if is_file {
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        let root = SVGBackend::new(target, (1000, 1500)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (top, bottom) = root.split_vertically(750);
        draw_top_view(ev, &top)?;
        draw_errors(ev, &bottom)?;
        root.present()
            .map_err(plot_err)
            .with_context(|| format!("cannot write {}", target.display()))?;
        return Ok(vec![target.to_path_buf()]);
    }
    std::fs::create_dir_all(target)
        .with_context(|| format!("cannot create plot directory {}", target.display()))?;
    let xy = target.join("trajectory_xy.svg");
    let root = SVGBackend::new(&xy, (1000, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    draw_top_view(ev, &root)?;
    root.present()
        .map_err(plot_err)
        .with_context(|| format!("cannot write {}", xy.display()))?;
    drop(root);
    let errors = target.join("errors_vs_distance.svg");
    let root = SVGBackend::new(&errors, (1000, 750)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    draw_errors(ev, &root)?;
    root.present()
        .map_err(plot_err)
        .with_context(|| format!("cannot write {}", errors.display()))?;
    drop(root);
    Ok(vec![xy, errors])
}

fn plot_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

fn stride(n: usize) -> usize {
    n.div_ceil(MAX_PLOT_POINTS).max(1)
}

/// Range with a margin, never empty (a constant series still gets a visible band).
fn padded(min: f64, max: f64) -> std::ops::Range<f64> {
    let span = (max - min).max(1e-3);
    (min - 0.05 * span)..(max + 0.05 * span)
}

fn draw_top_view(ev: &Evaluation, area: &DrawingArea<SVGBackend<'_>, Shift>) -> Result<()> {
    let xy = |t: &crate::eval::Trajectory| -> Vec<(f64, f64)> {
        let s = stride(t.len());
        t.poses
            .iter()
            .step_by(s)
            .map(|p| (p.translation.x, p.translation.y))
            .collect()
    };
    let truth = xy(&ev.truth);
    let est = xy(&ev.est);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in truth.iter().chain(&est) {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    // Equal scale on both axes, so that a heading error looks like one.
    let (w, h) = area.dim_in_pixel();
    let aspect = f64::from(w.saturating_sub(80).max(1)) / f64::from(h.saturating_sub(100).max(1));
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let half_y = (0.5 * (y1 - y0)).max(0.5 * (x1 - x0) / aspect).max(0.5) * 1.05;
    let half_x = half_y * aspect;
    let mut chart = ChartBuilder::on(area)
        .caption("Trajectory from above (G: East, North)", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((cx - half_x)..(cx + half_x), (cy - half_y)..(cy + half_y))
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .x_desc("East [m]")
        .y_desc("North [m]")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(LineSeries::new(truth, TRUTH_COLOR.stroke_width(2)))
        .map_err(plot_err)?
        .label("truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TRUTH_COLOR.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(est, EST_COLOR.stroke_width(2)))
        .map_err(plot_err)?
        .label("estimate")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], EST_COLOR.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    Ok(())
}

fn draw_errors(ev: &Evaluation, area: &DrawingArea<SVGBackend<'_>, Shift>) -> Result<()> {
    let s = stride(ev.distance_m.len());
    let d_max = ev.distance_travelled_m().max(1e-3);
    let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);

    let ape: Vec<(f64, f64)> = ev
        .distance_m
        .iter()
        .zip(&ev.ape)
        .step_by(s)
        .map(|(&d, &e)| (d, e))
        .collect();
    let ape_max = ev.ape_stats.max;
    let mut chart = ChartBuilder::on(&top)
        .caption(
            "APE translation (no alignment) vs distance travelled",
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..d_max, padded(0.0, ape_max))
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .x_desc("distance travelled [m]")
        .y_desc("error [m]")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(LineSeries::new(ape, EST_COLOR.stroke_width(2)))
        .map_err(plot_err)?;

    let yaw: Vec<(f64, f64)> = ev
        .distance_m
        .iter()
        .zip(&ev.yaw_err_deg)
        .step_by(s)
        .map(|(&d, &e)| (d, e))
        .collect();
    let yaw_lim = ev.yaw_abs_stats.max;
    let mut chart = ChartBuilder::on(&bottom)
        .caption(
            "Yaw error (estimate − truth) vs distance travelled",
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..d_max, padded(-yaw_lim, yaw_lim))
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .x_desc("distance travelled [m]")
        .y_desc("yaw error [deg]")
        .draw()
        .map_err(plot_err)?;
    chart
        .draw_series(LineSeries::new(yaw, YAW_COLOR.stroke_width(2)))
        .map_err(plot_err)?;
    Ok(())
}
