//! `mavtrack rollout`: open-loop replay from a file, and the smoke run.

use mavtrack::config::Config;
use mavtrack::rollout::{run_smoke, ScriptedPolicy};
use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-rollout-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mavtrack"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

#[test]
fn replay_writes_one_row_per_step_and_hover_stays_put() {
    let init = tmp("hover.json");
    std::fs::write(
        &init,
        r#"{"p": [1, 2, 3], "quaternion": [1, 0, 0, 0], "thrust": 9.8, "alpha": 1.0, "delay": 0.03,
            "target": {"family": "fixed", "p0": [1.75, 2, 3]}}"#,
    )
    .unwrap();
    let acts = tmp("zeros.csv");
    std::fs::write(&acts, format!("a0,a1,a2,a3\n{}", "0,0,0,0\n".repeat(50))).unwrap();
    let out = tmp("states.csv");
    let st = bin()
        .args(["rollout", "--init"])
        .arg(&init)
        .arg("--actions")
        .arg(&acts)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let mut rdr = csv::Reader::from_path(&out).unwrap();
    let hdr = rdr.headers().unwrap().clone();
    let col = |n: &str| hdr.iter().position(|h| h == n).unwrap();
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 51);
    for r in &rows {
        assert_eq!(r[col("p_z")].parse::<f32>().unwrap(), 3.0);
        assert_eq!(r[col("y_x")].parse::<f32>().unwrap(), 0.75);
        assert_eq!(r[col("terminated")].parse::<u8>().unwrap(), 0);
    }
    assert_eq!(rows[50][col("reward")].parse::<f32>().unwrap(), 1.0);
}

#[test]
fn replay_stops_at_a_collision_and_the_example_files_run() {
    let init = tmp("close.json");
    std::fs::write(
        &init,
        r#"{"p": [0, 0, 0], "quaternion": [1, 0, 0, 0], "thrust": 9.8, "alpha": 1.0, "delay": 0.0,
            "target": {"family": "ramp", "p0": [0.75, 0, 0], "velocity": [-1.0, 0, 0]}}"#,
    )
    .unwrap();
    let acts = tmp("zeros2.csv");
    std::fs::write(&acts, format!("a0,a1,a2,a3\n{}", "0,0,0,0\n".repeat(100))).unwrap();
    let out = tmp("close.csv");
    assert!(bin()
        .args(["rollout", "--init"])
        .arg(&init)
        .arg("--actions")
        .arg(&acts)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap()
        .success());
    let rows: Vec<csv::StringRecord> = csv::Reader::from_path(&out)
        .unwrap()
        .records()
        .map(|r| r.unwrap())
        .collect();
    // Closing at 1 m/s from 0.75 m: |y| < 0.4 m after 0.35 s, i.e. on step 8.
    assert_eq!(rows.len(), 9);
    let last = rows.last().unwrap();
    assert_eq!(&last[20], "-10");
    let ex = tmp("example.csv");
    let st = bin()
        .args([
            "rollout",
            "--init",
            "configs/examples/init_hover.json",
            "--actions",
            "configs/examples/actions_wobble.csv",
            "--out",
        ])
        .arg(&ex)
        .status()
        .unwrap();
    assert!(st.success());
}

#[test]
fn bad_initial_states_get_clear_errors() {
    let acts = tmp("one.csv");
    std::fs::write(&acts, "a0,a1,a2,a3\n0,0,0,0\n").unwrap();
    for (json, want) in [
        (
            r#"{"p": [0,0,0], "quaternion": [2,0,0,0], "thrust": 9.8, "alpha": 1, "delay": 0, "target": {"family": "fixed", "p0": [1,0,0]}}"#,
            "unit quaternion",
        ),
        (
            r#"{"p": [0,0,0], "quaternion": [1,0,0,0], "thrust": 50, "alpha": 1, "delay": 0, "target": {"family": "fixed", "p0": [1,0,0]}}"#,
            "thrust = 50",
        ),
        (
            r#"{"p": [0,0,0], "quaternion": [1,0,0,0], "thrust": 9.8, "alpha": 1, "delay": 0.5, "target": {"family": "fixed", "p0": [1,0,0]}}"#,
            "delay = 0.5",
        ),
        (
            r#"{"p": [0,0,0], "quaternion": [1,0,0,0], "thrust": 9.8, "alpha": 1, "delay": 0, "target": {"family": "spiral", "p0": [1,0,0]}}"#,
            "spiral",
        ),
        (
            r#"{"p": [0,0,0], "rotation": [[2,0,0],[0,1,0],[0,0,1]], "thrust": 9.8, "alpha": 1, "delay": 0, "target": {"family": "fixed", "p0": [1,0,0]}}"#,
            "not a rotation",
        ),
    ] {
        let init = tmp("bad.json");
        std::fs::write(&init, json).unwrap();
        let o = bin()
            .args(["rollout", "--init"])
            .arg(&init)
            .arg("--actions")
            .arg(&acts)
            .arg("--out")
            .arg(tmp("x.csv"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(want) && !err.contains("panicked"),
            "{want}: {err}"
        );
    }
    let bad_acts = tmp("nan.csv");
    std::fs::write(&bad_acts, "a0,a1,a2,a3\n0,0,0,0\n0,NaN,0,0\n").unwrap();
    let o = bin()
        .args([
            "rollout",
            "--init",
            "configs/examples/init_hover.json",
            "--actions",
        ])
        .arg(&bad_acts)
        .arg("--out")
        .arg(tmp("y.csv"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("row 3, column a1 = NaN"),
        "{err}"
    );
}

#[test]
fn smoke_run_reports_episodes() {
    let c = Config::default();
    let s = run_smoke(&c, ScriptedPolicy::Random, 64, 400, false).unwrap();
    assert!(s.episodes > 0, "random actions lose the target within 20 s");
    assert!(s.mean_err > 0.1);
    assert!(s.steps_per_sec > 0.0);
}
