//! Figures with plotters, each as PNG and SVG: evaluation heat maps and the approach (error
//! per second since the start), one episode's 3-D trajectories and its error/distance curves
//! (paper Figs. 2-5), and training curves.

use crate::config::Config;
use crate::eval::{CellResult, Trace};
use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

fn both(
    path_stem: &Path,
    size: (u32, u32),
    draw: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
    draw_svg: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
) -> Result<()> {
    // Append (not replace) the extension: stems like `trajectory_a1.0_d0ms` contain dots.
    let with = |ext: &str| std::path::PathBuf::from(format!("{}.{ext}", path_stem.display()));
    let (png, svg) = (with("png"), with("svg"));
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()
            .with_context(|| format!("writing {}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw_svg(&root)?;
        root.present()
            .with_context(|| format!("writing {}", svg.display()))?;
    }
    Ok(())
}

macro_rules! twice {
    ($stem:expr, $size:expr, |$root:ident| $body:block) => {
        both($stem, $size, |$root| $body, |$root| $body)
    };
}

/// Heat map of the mean error of one method over the grid (colour: log scale).
pub fn heatmap(
    path_stem: &Path,
    rs: &[CellResult],
    method: &str,
    alphas: &[f64],
    delays: &[f64],
) -> Result<()> {
    let cells: Vec<&CellResult> = rs.iter().filter(|r| r.method == method).collect();
    let max = cells.iter().map(|r| r.mean_cm).fold(1.0f64, f64::max).ln();
    twice!(path_stem, (900, 520), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("{method}: mean tracking error [cm]"),
                ("sans-serif", 24),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            // Cell (i, j) is centred on (i, j), so the tick labels sit in the middle of their rows and columns.
            .build_cartesian_2d(
                -0.5f64..alphas.len() as f64 - 0.5,
                -0.5f64..delays.len() as f64 - 0.5,
            )?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("alpha")
            .y_desc("delay [ms]")
            .x_labels(alphas.len())
            .y_labels(delays.len())
            .x_label_formatter(&|x| {
                if (x - x.round()).abs() < 1e-6 {
                    alphas
                        .get(x.round() as usize)
                        .map_or(String::new(), |a| format!("{a:.1}"))
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|y| {
                if (y - y.round()).abs() < 1e-6 {
                    delays
                        .get(y.round() as usize)
                        .map_or(String::new(), |d| format!("{:.0}", d * 1000.0))
                } else {
                    String::new()
                }
            })
            .draw()?;
        for (i, a) in alphas.iter().enumerate() {
            for (j, d) in delays.iter().enumerate() {
                if let Some(r) = cells
                    .iter()
                    .find(|r| (r.alpha - a).abs() < 1e-9 && (r.delay - d).abs() < 1e-9)
                {
                    let t = (r.mean_cm.max(1.0).ln() / max.max(1e-9)).clamp(0.0, 1.0);
                    let colour = HSLColor(0.66 * (1.0 - t), 0.8, 0.5);
                    let (x, y) = (i as f64, j as f64);
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                        colour.filled(),
                    )))?;
                    chart.draw_series(std::iter::once(Text::new(
                        format!("{:.1}", r.mean_cm),
                        (x - 0.3, y + 0.1),
                        ("sans-serif", 16).into_font().color(&BLACK),
                    )))?;
                }
            }
        }
        Ok(())
    })
}

/// The approach: mean |e| per second since the start ([`CellResult::mean_cm_by_second`]) of
/// every method at each of `cells` (alpha, delay), log scale.
pub fn approach(path_stem: &Path, rs: &[CellResult], cells: &[(f64, f64)]) -> Result<()> {
    let mut curves = Vec::new();
    for &(a, d) in cells {
        for r in rs
            .iter()
            .filter(|r| (r.alpha - a).abs() < 1e-9 && (r.delay - d).abs() < 1e-9)
        {
            let pts: Vec<(f64, f64)> = (r.mean_cm_by_second.iter().enumerate())
                .filter(|(_, e)| e.is_finite() && **e > 0.0)
                .map(|(i, &e)| (i as f64 + 0.5, e))
                .collect();
            let label = format!("{} alpha {a:.1}, {:.0} ms", r.method, 1000.0 * d);
            curves.push((label, pts));
        }
    }
    let all = || curves.iter().flat_map(|(_, p)| p.iter().copied());
    let t_max = all().map(|x| x.0 + 0.5).fold(1.0, f64::max);
    let e_hi = all().map(|x| x.1).fold(1.0, f64::max);
    let e_lo = all().map(|x| x.1).fold(e_hi, f64::min);
    log_curves(
        path_stem,
        "the approach: mean |e| per second",
        ("time since the start [s]", "mean |e| over the runs [cm]"),
        (t_max, 0.5 * e_lo, 2.0 * e_hi),
        &[
            0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 1e3, 1e4, 1e5,
        ],
        &curves,
    )
}

/// Labelled curves over `0..x_max` on a log-scale y axis `y_lo..y_hi` with tick labels at
/// `keys`, and their legend.
fn log_curves(
    path_stem: &Path,
    caption: &str,
    (x_desc, y_desc): (&str, &str),
    (x_max, y_lo, y_hi): (f64, f64, f64),
    keys: &[f64],
    curves: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    twice!(path_stem, (900, 450), |root| {
        let mut c = ChartBuilder::on(root)
            .caption(caption, ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(
                0.0..x_max,
                (y_lo..y_hi).log_scale().with_key_points(keys.to_vec()),
            )?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .y_label_formatter(&|y| format!("{y}"))
            .draw()?;
        for (k, (label, pts)) in curves.iter().enumerate() {
            let colour = Palette99::pick(k).to_rgba();
            c.draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour));
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// Paper Fig. 2/4: tracker and target paths in 3-D, several controllers overlaid.
pub fn trajectories_3d(path_stem: &Path, title: &str, traces: &[(&str, &Trace)]) -> Result<()> {
    let all = traces
        .iter()
        .flat_map(|(_, t)| t.p.iter().chain(t.target.iter()).copied());
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in all {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let pad = |i: usize| ((hi[i] - lo[i]) * 0.05).max(0.1);
    let colours = [BLUE, RGBColor(120, 120, 120), GREEN, MAGENTA];
    twice!(path_stem, (900, 760), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(10)
            .build_cartesian_3d(
                (lo[0] - pad(0))..(hi[0] + pad(0)),
                (lo[2] - pad(2))..(hi[2] + pad(2)),
                (lo[1] - pad(1))..(hi[1] + pad(1)),
            )?;
        chart.configure_axes().draw()?;
        if let Some((_, t)) = traces.first() {
            chart
                .draw_series(LineSeries::new(
                    t.target.iter().map(|p| (p[0], p[2], p[1])),
                    RED.stroke_width(2),
                ))?
                .label("target")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RED));
        }
        for (k, (name, t)) in traces.iter().enumerate() {
            let c = colours[k % colours.len()];
            chart
                .draw_series(LineSeries::new(
                    t.p.iter().map(|p| (p[0], p[2], p[1])),
                    c.stroke_width(2),
                ))?
                .label(format!("tracker ({name})"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// Paper Fig. 3/5: tracking error and relative distance over time, keep-out radius dashed.
pub fn error_and_distance(path_stem: &Path, title: &str, trace: &Trace, y_m: f32) -> Result<()> {
    let t_end = trace.t.last().copied().unwrap_or(1.0);
    let e_max = trace.err.iter().copied().fold(0.05f32, f32::max) * 1.1;
    let d_max = trace.dist.iter().copied().fold(1.0f32, f32::max) * 1.1;
    twice!(path_stem, (900, 640), |root| {
        let (top, bottom) = root.split_vertically(320);
        let mut c1 = ChartBuilder::on(&top)
            .caption(title, ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0f32..t_end, 0f32..e_max)?;
        c1.configure_mesh()
            .x_desc("t [s]")
            .y_desc("|e| [m]")
            .draw()?;
        c1.draw_series(LineSeries::new(
            trace.t.iter().zip(&trace.err).map(|(t, e)| (*t, *e)),
            BLUE.stroke_width(2),
        ))?;
        let mut c2 = ChartBuilder::on(&bottom)
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0f32..t_end, 0f32..d_max)?;
        c2.configure_mesh()
            .x_desc("t [s]")
            .y_desc("|y| [m]")
            .draw()?;
        c2.draw_series(LineSeries::new(
            trace.t.iter().zip(&trace.dist).map(|(t, d)| (*t, *d)),
            BLUE.stroke_width(2),
        ))?;
        // Keep-out radius, dashed.
        let n = 60;
        let dashes = (0..n).filter(|k| k % 2 == 0).map(|k| {
            let (a, b) = (
                t_end * k as f32 / n as f32,
                t_end * (k + 1) as f32 / n as f32,
            );
            PathElement::new(vec![(a, y_m), (b, y_m)], RED.stroke_width(2))
        });
        c2.draw_series(dashes)?;
        Ok(())
    })
}

/// A count for an axis label: 200k, 1.5M.
fn count_label(x: f64) -> String {
    if x.abs() >= 1e6 {
        format!("{}M", (x / 1e5).round() / 10.0)
    } else if x.abs() >= 1e3 {
        format!("{}k", (x / 1e2).round() / 10.0)
    } else {
        format!("{x}")
    }
}

/// The named columns of a run's `metrics.csv`, one array per row (NaN where a row has no
/// value, e.g. the evaluation columns between evaluations).
fn read_columns<const N: usize>(metrics_csv: &Path, names: [&str; N]) -> Result<Vec<[f64; N]>> {
    let mut rdr = csv::Reader::from_path(metrics_csv)
        .with_context(|| format!("cannot read {}", metrics_csv.display()))?;
    let hdr = rdr.headers()?.clone();
    let mut cols = [0usize; N];
    for (c, name) in cols.iter_mut().zip(names) {
        *c = hdr
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{}: no column {name}", metrics_csv.display()))?;
    }
    let mut rows = Vec::new();
    for rec in rdr.records() {
        let rec = rec?;
        rows.push(cols.map(|i| {
            rec.get(i)
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        }));
    }
    Ok(rows)
}

/// Learning curves of several runs in one figure, against training wall-clock minutes, one
/// colour per run: the selection score (the geometric mean of the median-run errors on the
/// runs' selection cells, `train.select_*`) where every run has one, else each run's
/// training-evaluation error (its fixed episodes).
pub fn learning_curves(path_stem: &Path, runs: &[(String, std::path::PathBuf)]) -> Result<()> {
    let mut tables = Vec::new();
    for (_, dir) in runs {
        let csv = dir.join("metrics.csv");
        let [a, b] = ["select_cm", "eval_err"].map(|col| read_columns(&csv, ["wall_s", col]));
        // Runs from before the selection columns have no select_cm: they take the evaluation's.
        tables.push((a.unwrap_or_default(), b?));
    }
    let finite = |rows: &[[f64; 2]]| rows.iter().any(|r| r[1].is_finite());
    let selection = tables.iter().all(|(s, _)| finite(s));
    let mut curves = Vec::new();
    for ((label, dir), (sel, ev)) in runs.iter().zip(&tables) {
        let (rows, to_cm) = if selection { (sel, 1.0) } else { (ev, 100.0) };
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r[0].is_finite() && r[1].is_finite() && r[1] > 0.0)
            .map(|r| (r[0] / 60.0, to_cm * r[1]))
            .collect();
        anyhow::ensure!(!pts.is_empty(), "{}: no evaluation yet", dir.display());
        curves.push((label.clone(), pts));
    }
    let (caption, y_desc) = if selection {
        (
            "selection cells during training",
            "geometric mean of the cells' median-run |e| [cm]",
        )
    } else {
        (
            "evaluation error during training",
            "evaluation mean |e| [cm]",
        )
    };
    let all = || curves.iter().flat_map(|(_, p)| p.iter().copied());
    let t_max = all().map(|x| x.0).fold(0.1, f64::max);
    let e_hi = all().map(|x| x.1).fold(1.0, f64::max);
    let e_lo = all().map(|x| x.1).fold(e_hi, f64::min);
    log_curves(
        path_stem,
        caption,
        ("training wall-clock [min]", y_desc),
        (t_max, 0.5 * e_lo, e_hi),
        &[
            1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0, 200.0, 500.0, 1e3, 1e4,
        ],
        &curves,
    )
}

/// Training curves from a run's `metrics.csv`, its columns read by name: the episode return
/// and the tracking error of training episodes (blue) and of the deterministic evaluations
/// (red) against environment steps, and the evaluation error against wall-clock minutes.
pub fn training_curves(path_stem: &Path, metrics_csv: &Path) -> Result<()> {
    let rows: Vec<[f64; 6]> = read_columns(
        metrics_csv,
        [
            "env_steps",
            "ep_return",
            "ep_mean_err",
            "eval_return",
            "eval_err",
            "wall_s",
        ],
    )?;
    anyhow::ensure!(!rows.is_empty(), "{}: no rows yet", metrics_csv.display());
    let x_max = rows.iter().map(|r| r[0]).fold(1.0, f64::max);
    let t_max = rows
        .iter()
        .map(|r| r[5] / 60.0)
        .filter(|t| t.is_finite())
        .fold(0.1, f64::max);
    let finite = |k: usize| rows.iter().map(move |r| r[k]).filter(|x| x.is_finite());
    let (r_lo, r_hi) = (
        finite(1).chain(finite(3)).fold(0.0, f64::min),
        finite(1).chain(finite(3)).fold(1.0, f64::max),
    );
    let e_hi = finite(2).chain(finite(4)).fold(0.01, f64::max);
    let steps_label = |x: &f64| count_label(*x);
    twice!(path_stem, (900, 900), |root| {
        let panels = root.split_evenly((3, 1));
        let mut c1 = ChartBuilder::on(&panels[0])
            .caption("training", ("sans-serif", 22))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, r_lo..r_hi)?;
        c1.configure_mesh()
            .x_desc("env steps")
            .y_desc("episode return")
            .x_label_formatter(&steps_label)
            .draw()?;
        c1.draw_series(LineSeries::new(
            rows.iter()
                .filter(|r| r[1].is_finite())
                .map(|r| (r[0], r[1])),
            BLUE,
        ))?
        .label("training episodes")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLUE));
        c1.draw_series(
            rows.iter()
                .filter(|r| r[3].is_finite())
                .map(|r| Circle::new((r[0], r[3]), 4, RED.filled())),
        )?
        .label("evaluation")
        .legend(|(x, y)| Circle::new((x + 9, y), 4, RED.filled()));
        c1.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        let mut c2 = ChartBuilder::on(&panels[1])
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (0.001..e_hi).log_scale())?;
        c2.configure_mesh()
            .x_desc("env steps")
            .y_desc("mean |e| [m]")
            .x_label_formatter(&steps_label)
            .draw()?;
        c2.draw_series(LineSeries::new(
            rows.iter()
                .filter(|r| r[2].is_finite() && r[2] > 0.0)
                .map(|r| (r[0], r[2])),
            BLUE,
        ))?;
        c2.draw_series(
            rows.iter()
                .filter(|r| r[4].is_finite() && r[4] > 0.0)
                .map(|r| Circle::new((r[0], r[4]), 4, RED.filled())),
        )?;
        let mut c3 = ChartBuilder::on(&panels[2])
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, (0.001..e_hi).log_scale())?;
        c3.configure_mesh()
            .x_desc("training wall-clock [min]")
            .y_desc("evaluation |e| [m]")
            .draw()?;
        c3.draw_series(LineSeries::new(
            rows.iter()
                .filter(|r| r[4].is_finite() && r[4] > 0.0 && r[5].is_finite())
                .map(|r| (r[5] / 60.0, r[4])),
            RED,
        ))?;
        Ok(())
    })
}

/// `mavtrack plot episode`: run `run` of the cell (alpha, delay) of `c`'s evaluation for each
/// controller; writes each one's error-and-distance figure and trace (CSV) and one 3-D figure
/// of all paths into `out`. Returns a line per controller and one naming the folder.
pub fn episode_figures(
    c: &Config,
    ctrls: &[crate::eval::Controller],
    alpha: f64,
    delay: f64,
    run: usize,
    out: &Path,
) -> Result<Vec<String>> {
    let cell = crate::eval::cell_config(c, alpha, delay);
    cell.validate()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let ms = delay * 1000.0;
    let (mut traces, mut lines) = (Vec::new(), Vec::new());
    for k in ctrls {
        let (res, tr) = crate::eval::run_cell(&cell, k, run + 1, Some(run))?;
        let tr = tr.context("run_cell returns the trace it was asked for")?;
        let stem = out.join(format!("tracking_{}_a{alpha:.1}_d{ms:.0}ms", k.name()));
        error_and_distance(
            &stem,
            &format!("{}: alpha {alpha:.1}, delay {ms:.0} ms", k.name()),
            &tr,
            c.task.min_distance as f32,
        )?;
        tr.write_csv(&std::path::PathBuf::from(format!("{}.csv", stem.display())))?;
        lines.push(format!(
            "{}: mean |e| {:.2} cm over runs 0..={run}",
            k.name(),
            res.mean_cm
        ));
        traces.push((k.name(), tr));
    }
    let refs: Vec<(&str, &crate::eval::Trace)> = traces.iter().map(|(n, t)| (*n, t)).collect();
    trajectories_3d(
        &out.join(format!("trajectory_a{alpha:.1}_d{ms:.0}ms")),
        &format!("alpha {alpha:.1}, delay {ms:.0} ms"),
        &refs,
    )?;
    lines.push(format!("figures in {}", out.display()));
    Ok(lines)
}
