//! The stress suite: its blocks are the cells outside Table I's box (the paper's training
//! range and the test grid's) that the robustness targets name, the fast block's targets are
//! faster than the test grid's, and a run writes every block's tables and the summary.

use mavtrack::config::Config;
use mavtrack::control::LqgDesign;
use mavtrack::env::SimParams;
use mavtrack::eval::suite::{block_config, run_suite, stress_blocks, FAST_PERIOD_FACTOR};
use mavtrack::eval::Controller;

#[test]
fn the_stress_blocks_are_the_cells_outside_table_one() {
    let blocks = stress_blocks();
    let cells: Vec<(f64, f64, bool)> = blocks
        .iter()
        .flat_map(|b| {
            b.alphas
                .iter()
                .flat_map(move |&a| b.delays.iter().map(move |&d| (a, d, b.fast_targets)))
        })
        .collect();
    assert_eq!(cells.len(), 4 * 4 + 3 * 3 + 3 * 2);
    let c = Config::default();
    let paper =
        Config::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml"))
            .unwrap();
    let (lo, hi) = (paper.domain.alpha, paper.domain.delay);
    for &(a, d, fast) in &cells {
        // Each cell is outside Table I's box in mass, delay or target speed.
        assert!(
            fast || a < lo[0] || a > lo[1] || d > hi[1],
            "({a}, {d}) is inside Table I's box"
        );
    }
    let fast = block_config(&c, blocks.iter().find(|b| b.fast_targets).unwrap());
    let peak = |k: f64| std::f64::consts::TAU / k; // per-axis peak speed of a sinusoid, m/s
    assert!(
        (peak(fast.eval.period_factor[0]) - 3.0).abs() < 1e-9
            && fast.eval.period_factor == FAST_PERIOD_FACTOR
    );
    assert!(
        peak(fast.eval.period_factor[0]) > peak(paper.target.period_factor[0]) * 2.0,
        "faster than any target of Table I and of the test grid"
    );
    assert_eq!(c.eval.period_factor, paper.target.period_factor);
    assert!(fast.eval.ramp_speed[1] == 3.0 && fast.validate().is_ok());
    // The fast block's runs fly its targets: the cell config carries them to the episodes.
    let cell = mavtrack::eval::cell_config(&fast, 1.0, 0.0);
    assert_eq!(cell.target.period_factor, FAST_PERIOD_FACTOR);
}

#[test]
fn a_suite_run_writes_every_block_and_a_summary() {
    let mut c = Config::default();
    c.eval.runs = 2;
    c.eval.duration = 4.0;
    let lqg = Controller::Lqg(Box::new(
        LqgDesign::new(&c.lqg, &SimParams::from_config(&c)).unwrap(),
    ));
    let out = std::env::temp_dir().join(format!("mavtrack-suite-{}", std::process::id()));
    let summary = run_suite(&c, &[lqg], &out, false).unwrap();
    let rows: Vec<&str> = summary.lines().skip(2).collect();
    assert_eq!(rows.len(), 3, "{summary}");
    for (row, b) in rows.iter().zip(stress_blocks()) {
        assert!(
            row.starts_with(&format!(
                "| {} | {} |",
                b.name,
                b.alphas.len() * b.delays.len()
            )),
            "{row}"
        );
        assert!(
            row.contains("| 0 / "),
            "the baseline never diverges in the suite (0 of 620 runs at 20 x 40 s): {row}"
        );
        assert!(out.join(b.name).join("table.md").exists());
    }
    assert_eq!(
        std::fs::read_to_string(out.join("summary.md")).unwrap(),
        summary
    );
}
