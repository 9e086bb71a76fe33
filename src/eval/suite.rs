//! The evaluation suites: grids of blocks, each run like Table II on the validation model and
//! reported the same way, then summarised side by side. `mavtrack eval --suite stress`: cells
//! just outside the training box, where a controller that only interpolates may fly away;
//! `--suite far-start`: the test conditions with the target spawned metres from the set point,
//! where a controller must come back from an error it never starts with in the test grid.

use super::report::grid_and_report;
use super::{CellResult, Controller};
use crate::config::Config;
use anyhow::Result;
use std::fmt::Write as _;
use std::path::Path;

/// One grid of the suite.
#[derive(Clone, Debug, PartialEq)]
pub struct Block {
    /// Folder and row name.
    pub name: &'static str,
    /// Gains of the grid.
    pub alphas: Vec<f64>,
    /// Delays of the grid, s.
    pub delays: Vec<f64>,
    /// Fast targets: sinusoids with k in [`FAST_PERIOD_FACTOR`] and ramps at [`FAST_RAMP_SPEED`].
    pub fast_targets: bool,
    /// The target's spawn noise std sigma_s, m, in place of `eval.spawn_std` (None: that).
    pub spawn_std: Option<f64>,
}

/// Period factor k of the fast sinusoids: per-axis peak speed 2 pi / k from 1.26 m/s (the
/// training range's fastest) to 3.0 m/s.
pub const FAST_PERIOD_FACTOR: [f64; 2] = [std::f64::consts::TAU / 3.0, 5.0];
/// Speed range of the fast ramps, m/s.
pub const FAST_RAMP_SPEED: [f64; 2] = [1.2, 3.0];

/// The blocks: masses outside [0.6, 1.4] under delays up to 100 ms; the trained masses under
/// 60-100 ms; fast targets at the trained masses and delays.
pub fn stress_blocks() -> Vec<Block> {
    vec![
        Block {
            name: "mass",
            alphas: vec![0.4, 0.5, 1.5, 1.6],
            delays: vec![0.0, 0.05, 0.08, 0.1],
            fast_targets: false,
            spawn_std: None,
        },
        Block {
            name: "delay",
            alphas: vec![0.6, 1.0, 1.4],
            delays: vec![0.06, 0.08, 0.1],
            fast_targets: false,
            spawn_std: None,
        },
        Block {
            name: "fast_targets",
            alphas: vec![0.6, 1.0, 1.4],
            delays: vec![0.0, 0.05],
            fast_targets: true,
            spawn_std: None,
        },
    ]
}

/// The far-start blocks: Table II's corners and centre column (alpha {0.6, 1.0, 1.4} x {0,
/// 50 ms}) with the target spawned at sigma_s = 0.5, 1 and 2 m (Table I: 0.1 m), a start
/// error of 0.8, 1.6 and 3.2 m on average.
pub fn far_start_blocks() -> Vec<Block> {
    [("spawn_0.5m", 0.5), ("spawn_1m", 1.0), ("spawn_2m", 2.0)]
        .into_iter()
        .map(|(name, std)| Block {
            name,
            alphas: vec![0.6, 1.0, 1.4],
            delays: vec![0.0, 0.05],
            fast_targets: false,
            spawn_std: Some(std),
        })
        .collect()
}

/// `base` with the block's grid (and target speeds); everything else as in `base.eval`.
pub fn block_config(base: &Config, b: &Block) -> Config {
    let mut c = base.clone();
    c.eval.alphas.clone_from(&b.alphas);
    c.eval.delays.clone_from(&b.delays);
    if b.fast_targets {
        c.eval.period_factor = FAST_PERIOD_FACTOR;
        c.eval.ramp_speed = FAST_RAMP_SPEED;
    }
    if let Some(std) = b.spawn_std {
        c.eval.spawn_std = std;
    }
    c
}

/// `base` with the targets of the block called `name` of either suite (its grid too), for
/// replaying one of its runs; an unknown name is an error that lists the blocks.
pub fn block_named(base: &Config, name: &str) -> Result<Config> {
    let blocks: Vec<Block> = stress_blocks()
        .into_iter()
        .chain(far_start_blocks())
        .collect();
    match blocks.iter().find(|b| b.name == name) {
        Some(b) => Ok(block_config(base, b)),
        None => {
            let names: Vec<&str> = blocks.iter().map(|b| b.name).collect();
            anyhow::bail!(
                "--block {name}: not a suite's block (one of {})",
                names.join(", ")
            )
        }
    }
}

/// Run every block of `blocks` for every controller; each block's tables and heat maps go to
/// `out/<block>`, and the summary (per block and controller: diverging runs, collisions, lost
/// targets; cells where the first controller's mean is below the second's) is returned.
pub fn run_suite(
    base: &Config,
    blocks: &[Block],
    ctrls: &[Controller],
    out: &Path,
    progress: bool,
) -> Result<String> {
    let methods: Vec<&str> = ctrls.iter().map(|k| k.name()).collect();
    let mut s = String::from("| block | cells |");
    for m in &methods {
        let _ = write!(s, " {m} div / coll / lost |");
    }
    if methods.len() == 2 {
        let _ = write!(s, " cells {} < {} |", methods[0], methods[1]);
    }
    s.push_str(&format!(
        "\n|---|---:|{}\n",
        "---:|".repeat(methods.len() + usize::from(methods.len() == 2))
    ));
    let mut diverging = String::new();
    for b in blocks {
        let c = block_config(base, b);
        c.validate()?;
        let (results, _) = grid_and_report(&c, ctrls, &out.join(b.name), progress)?;
        let cells = b.alphas.len() * b.delays.len();
        let _ = write!(s, "| {} | {cells} |", b.name);
        for m in &methods {
            let of = |f: fn(&CellResult) -> usize| {
                results
                    .iter()
                    .filter(|r| r.method == *m)
                    .map(f)
                    .sum::<usize>()
            };
            let _ = write!(
                s,
                " {} / {} / {} |",
                of(|r| r.diverged),
                of(|r| r.collisions),
                of(|r| r.lost)
            );
        }
        if methods.len() == 2 {
            let mean = |m: &str, a: f64, d: f64| {
                results
                    .iter()
                    .find(|r| r.method == m && r.alpha == a && r.delay == d)
                    .map_or(f64::NAN, |r| r.mean_cm)
            };
            let below = b
                .delays
                .iter()
                .flat_map(|&d| b.alphas.iter().map(move |&a| (a, d)))
                .filter(|&(a, d)| mean(methods[0], a, d) < mean(methods[1], a, d))
                .count();
            let _ = write!(s, " {below} of {cells} |");
        }
        s.push('\n');
        diverging.push_str(&diverging_runs(Some(b.name), &results));
    }
    if !diverging.is_empty() {
        let _ = write!(s, "\n{}", diverging_section(&diverging));
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("summary.md"), &s)?;
    Ok(s)
}

/// The list of [`diverging_runs`] under its heading.
pub fn diverging_section(list: &str) -> String {
    format!("Diverging runs; each cell's command (with --policy P) replays its first:\n{list}")
}

/// One markdown list item per cell and controller with a diverging run: its indices and the
/// `mavtrack plot episode` command that replays the first (`block`: a stress block's name, or
/// None for the test grid).
pub fn diverging_runs(block: Option<&str>, results: &[CellResult]) -> String {
    let mut s = String::new();
    for r in results.iter().filter(|r| !r.diverged_runs.is_empty()) {
        let runs: Vec<String> = r.diverged_runs.iter().map(usize::to_string).collect();
        let _ = writeln!(
            s,
            "- {}{} at alpha {}, {:.0} ms: runs {} (`mavtrack plot episode{} --alpha {} --delay {} --run {}`)",
            block.map_or(String::new(), |b| format!("{b}, ")),
            r.method,
            r.alpha,
            r.delay * 1000.0,
            runs.join(", "),
            block.map_or(String::new(), |b| format!(" --block {b}")),
            r.alpha,
            r.delay,
            r.diverged_runs[0]
        );
    }
    s
}
