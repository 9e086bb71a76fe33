//! Evaluation output: the Table II layout in markdown (rows delay x method, columns alpha x
//! (mu, sigma), the better mean per cell in bold), CSV and JSON with every number.

use super::CellResult;
use crate::config::{Config, StartThrust};
use anyhow::Result;
use std::fmt::Write as _;
use std::path::Path;

/// The definition printed with every table, naming the evaluation's model, noise and targets.
pub fn metric_note(c: &Config) -> String {
    let w = &c.eval.weights;
    let families: Vec<&str> = [
        (w.fixed, "fixed"),
        (w.sinusoid, "sinusoid"),
        (w.ramp, "ramp"),
    ]
    .iter()
    .filter(|(x, _)| *x > 0.0)
    .map(|(_, n)| *n)
    .collect();
    format!(
        "mu, sigma: mean and standard deviation of the tracking error |e| in cm over all steps of all runs of a cell \
({runs} runs x {dur} s, seed {seed}; {model} model, measurement noise std {noise} m, {fam} targets{stops}, start thrust {start}); runs are not cut at collisions. \
coll/lost/div: runs with a collision (|y| < y_m), a lost target, a divergence. Bold: the smaller mean of the cell.",
        runs = c.eval.runs,
        dur = c.eval.duration,
        model = format!("{:?}", c.eval.model).to_lowercase(),
        noise = c.task.noise_std,
        seed = c.eval.seed,
        fam = families.join(" and "),
        stops = if c.eval.stop_probability > 0.0 { format!(" (a stop with probability {})", c.eval.stop_probability) } else { String::new() },
        start = match c.eval.start_thrust {
            StartThrust::Fixed => format!("{} N", c.dynamics.initial_thrust),
            StartThrust::Hover => "alpha m0 g (hover)".to_string(),
        },
    )
}

fn find<'a>(rs: &'a [CellResult], m: &str, a: f64, d: f64) -> Option<&'a CellResult> {
    rs.iter()
        .find(|r| r.method == m && (r.alpha - a).abs() < 1e-9 && (r.delay - d).abs() < 1e-9)
}

/// The table as markdown; `methods` in row order, grid from the results.
pub fn markdown(rs: &[CellResult], alphas: &[f64], delays: &[f64], methods: &[&str]) -> String {
    let mut s = String::new();
    let _ = write!(s, "| delay | method |");
    for a in alphas {
        let _ = write!(s, " a={a:.1} mu | sigma |");
    }
    s.push_str(" coll/lost/div |\n|---|---|");
    for _ in alphas {
        s.push_str("---:|---:|");
    }
    s.push_str("---|\n");
    for &d in delays {
        for &m in methods {
            let _ = write!(s, "| {:.0} ms | {m} |", d * 1000.0);
            let (mut c, mut l, mut v) = (0, 0, 0);
            for &a in alphas {
                match find(rs, m, a, d) {
                    Some(r) => {
                        let best = methods
                            .iter()
                            .filter_map(|o| find(rs, o, a, d))
                            .all(|o| r.mean_cm <= o.mean_cm);
                        let mu = if best && methods.len() > 1 {
                            format!("**{:.1}**", r.mean_cm)
                        } else {
                            format!("{:.1}", r.mean_cm)
                        };
                        let _ = write!(s, " {mu} | {:.1} |", r.std_cm);
                        c += r.collisions;
                        l += r.lost;
                        v += r.diverged;
                    }
                    None => s.push_str(" - | - |"),
                }
            }
            let _ = writeln!(s, " {c}/{l}/{v} |");
        }
    }
    s
}

/// One row of `approach.csv`: a cell's mean |e| over one second of its runs.
#[derive(serde::Serialize)]
struct ApproachRow<'a> {
    method: &'a str,
    alpha: f64,
    delay: f64,
    t_start_s: usize,
    t_end_s: usize,
    mean_cm: f64,
}

/// The cells the approach figure draws: the one nearest alpha 1 at the smallest delay (the
/// nominal cell) and the smallest alpha at the largest delay (Table II's worst corner).
pub fn approach_cells(alphas: &[f64], delays: &[f64]) -> Vec<(f64, f64)> {
    let (Some(d_lo), Some(d_hi)) = (
        delays.iter().copied().reduce(f64::min),
        delays.iter().copied().reduce(f64::max),
    ) else {
        return Vec::new();
    };
    let nominal = alphas
        .iter()
        .copied()
        .min_by(|a, b| (a - 1.0).abs().total_cmp(&(b - 1.0).abs()));
    let light = alphas.iter().copied().reduce(f64::min);
    let mut cells: Vec<(f64, f64)> = nominal.map(|a| (a, d_lo)).into_iter().collect();
    if let Some(a) = light.filter(|&a| (a, d_hi) != cells[0]) {
        cells.push((a, d_hi));
    }
    cells
}

/// Write `results.csv`, `results.json`, `table.md` and `approach.csv` (every cell's mean |e|
/// per second, [`CellResult::mean_cm_by_second`]) into `dir`.
pub fn write_all(dir: &Path, c: &Config, rs: &[CellResult], methods: &[&str]) -> Result<String> {
    let (alphas, delays) = (&c.eval.alphas, &c.eval.delays);
    std::fs::create_dir_all(dir)?;
    let mut w = csv::Writer::from_path(dir.join("results.csv"))?;
    for r in rs {
        w.serialize(r)?;
    }
    w.flush()?;
    std::fs::write(dir.join("results.json"), serde_json::to_string_pretty(rs)?)?;
    let table = format!(
        "{}\n\n{}\n",
        markdown(rs, alphas, delays, methods),
        metric_note(c)
    );
    std::fs::write(dir.join("table.md"), &table)?;
    let mut w = csv::Writer::from_path(dir.join("approach.csv"))?;
    for r in rs {
        for (i, &mean_cm) in r.mean_cm_by_second.iter().enumerate() {
            w.serialize(ApproachRow {
                method: &r.method,
                alpha: r.alpha,
                delay: r.delay,
                t_start_s: i,
                t_end_s: i + 1,
                mean_cm,
            })?;
        }
    }
    w.flush()?;
    Ok(table)
}

/// The grid of `c` for every controller, its reports (markdown, CSV, JSON), one heat map per
/// controller and the approach figure ([`approach_cells`]) written to `out`: the results and
/// the markdown table.
pub fn grid_and_report(
    c: &Config,
    ctrls: &[super::Controller],
    out: &Path,
    progress: bool,
) -> Result<(Vec<CellResult>, String)> {
    let results = super::run_grid(c, ctrls, progress)?;
    let methods: Vec<&str> = ctrls.iter().map(|k| k.name()).collect();
    let table = write_all(out, c, &results, &methods)?;
    for m in &methods {
        crate::plot::heatmap(
            &out.join(format!("heatmap_{m}")),
            &results,
            m,
            &c.eval.alphas,
            &c.eval.delays,
        )?;
    }
    let cells = approach_cells(&c.eval.alphas, &c.eval.delays);
    crate::plot::approach(&out.join("approach"), &results, &cells)?;
    Ok((results, table))
}

/// `mavtrack eval`: [`grid_and_report`], then the table and a one-line summary.
pub fn evaluate_and_report(
    c: &Config,
    ctrls: &[super::Controller],
    out: &Path,
    progress: bool,
) -> Result<String> {
    let t0 = std::time::Instant::now();
    let (results, table) = grid_and_report(c, ctrls, out, progress)?;
    let diverging = match super::suite::diverging_runs(None, &results) {
        list if list.is_empty() => list,
        list => format!("{}\n", super::suite::diverging_section(&list)),
    };
    Ok(format!(
        "{table}\n{diverging}{} cells x {} runs x {} s in {:.1} s -> {}",
        results.len(),
        c.eval.runs,
        c.eval.duration,
        t0.elapsed().as_secs_f64(),
        out.display()
    ))
}
