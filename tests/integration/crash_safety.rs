//! Crash safety of `mavtrack train` as a user meets it: a real process killed with SIGKILL at
//! many moments (mid-run, while a checkpoint is being written, while old checkpoints are
//! deleted, during the final save, during the re-save of a resumed finished run) and resumed
//! each time ends with a final policy bit-identical to an uninterrupted run's and metrics rows
//! neither duplicated nor missing. Two processes on one run directory: the second is refused.

use mavtrack::config::Config;
use mavtrack::sac::policy::Policy;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-crash-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The tests' tiny run with a budget of `budget_updates`: checkpoints every 100 updates, so
/// a kill loses at most 100.
fn tiny_config(budget_updates: u64) -> Config {
    let mut c = common::tiny_config();
    c.train.budget_updates = budget_updates;
    c
}

fn write_config(root: &Path, c: &Config) -> PathBuf {
    let path = root.join("tiny.toml");
    std::fs::write(&path, toml::to_string(c).unwrap()).unwrap();
    path
}

/// `mavtrack train` on `run`: fresh with `config` unless `run` has a checkpoint to resume.
fn spawn_train(config: &Path, run: &Path) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_mavtrack"));
    cmd.arg("train").arg("--quiet");
    if run.join("ckpt/latest.json").exists() {
        cmd.arg("--resume").arg(run);
    } else {
        cmd.arg("--config").arg(config).arg("--out").arg(run);
    }
    cmd.stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A child process killed when dropped, so a failing assertion leaves no training behind.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn finish(config: &Path, run: &Path) {
    let out = spawn_train(config, run).wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// When to kill a session.
#[derive(Clone, Copy, Debug)]
enum Kill {
    /// This long after the start.
    After(Duration),
    /// As soon as a checkpoint's staging directory exists (a checkpoint is being written).
    WhileStaging,
    /// As soon as two `latest-*` directories exist (the new one is in place, the old one not
    /// yet deleted, the pointer about to move or just moved).
    WhileTwoCheckpoints,
}

/// Run a session until `kill` fires (SIGKILL) or it ends by itself; whether it was killed.
fn run_and_kill(config: &Path, run: &Path, kill: Kill) -> bool {
    let mut guard = KillOnDrop(spawn_train(config, run));
    let child = &mut guard.0;
    let t0 = Instant::now();
    let ckpt = run.join("ckpt");
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
            assert!(status.success(), "{kill:?}: the session failed: {err}");
            return false;
        }
        let entries = || {
            std::fs::read_dir(&ckpt)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
        };
        let fire = match kill {
            Kill::After(d) => t0.elapsed() >= d,
            Kill::WhileStaging => entries().any(|n| n.starts_with(".staging-latest")),
            Kill::WhileTwoCheckpoints => {
                entries().filter(|n| n.starts_with("latest-")).count() >= 2
            }
        };
        if fire {
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            return true;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            panic!("{kill:?}: the session did not end");
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// A policy file's actor and metadata, without the provenance (which records wall-clock time).
fn policy_without_provenance(path: &Path) -> (Vec<f32>, String) {
    let mut p = Policy::load(path).unwrap();
    p.meta.provenance.clear();
    (p.actor.params, format!("{:?}", p.meta))
}

#[test]
fn a_run_killed_at_any_moment_resumes_to_the_uninterrupted_result() {
    let root = dir("kills");
    let config = write_config(&root, &tiny_config(1500));
    let straight = root.join("straight");
    finish(&config, &straight);

    let killed = root.join("killed");
    let mut kills = 0;
    let mut schedule: Vec<Kill> = [15u64, 40, 80, 120, 170, 230, 300]
        .iter()
        .map(|&ms| Kill::After(Duration::from_millis(ms)))
        .collect();
    schedule.extend([
        Kill::WhileStaging,
        Kill::WhileTwoCheckpoints,
        Kill::WhileStaging,
        Kill::After(Duration::from_millis(120)),
    ]);
    schedule.extend([
        Kill::WhileTwoCheckpoints,
        Kill::WhileStaging,
        Kill::After(Duration::from_millis(200)),
    ]);
    for kill in schedule {
        kills += usize::from(run_and_kill(&config, &killed, kill));
    }
    finish(&config, &killed);
    // The run is finished: a resume re-saves its final checkpoint. Kill it there too, at
    // every stage of that save, then once at random, and resume again.
    for kill in [
        Kill::WhileStaging,
        Kill::WhileTwoCheckpoints,
        Kill::After(Duration::from_millis(60)),
        Kill::WhileStaging,
    ] {
        kills += usize::from(run_and_kill(&config, &killed, kill));
    }
    finish(&config, &killed);
    assert!(
        kills >= 10,
        "only {kills} sessions were killed: the schedule no longer hits the run"
    );

    for file in [
        "policy.safetensors",
        "policy_latest.safetensors",
        "policy_best.safetensors",
    ] {
        assert!(
            policy_without_provenance(&straight.join(file))
                == policy_without_provenance(&killed.join(file)),
            "{file} differs"
        );
    }
    let (a, b) = (
        common::metrics_without_timing(&straight),
        common::metrics_without_timing(&killed),
    );
    assert_eq!(a.len(), 1 + 1500 / 50);
    assert_eq!(a, b, "metrics rows duplicated, missing or different");
    // Nothing is left behind but one checkpoint of each kind.
    let names: Vec<String> = std::fs::read_dir(killed.join("ckpt"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(
        names.iter().filter(|n| n.starts_with("latest-")).count(),
        1,
        "{names:?}"
    );
    assert_eq!(
        names.iter().filter(|n| n.starts_with("best-")).count(),
        1,
        "{names:?}"
    );
    assert!(
        !names
            .iter()
            .any(|n| n.starts_with(".staging") || n.ends_with(".tmp")),
        "{names:?}"
    );
}

#[test]
fn a_second_train_on_the_same_run_directory_is_refused_at_once() {
    let root = dir("lock");
    let config = write_config(&root, &tiny_config(1_000_000));
    let run = root.join("run");
    let mut first = KillOnDrop(spawn_train(&config, &run));
    // Wait until the first holds the lock (it writes its pid there).
    let t0 = Instant::now();
    while !std::fs::read_to_string(run.join("train.lock"))
        .is_ok_and(|s| s.contains(&first.0.id().to_string()))
    {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the first session never took the lock"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    for resume in [false, true] {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_mavtrack"));
        cmd.args(["train", "--quiet"]);
        if resume {
            // It may have no checkpoint yet: the lock is checked first either way.
            cmd.arg("--resume").arg(&run);
            while !run.join("ckpt/latest.json").exists() {
                std::thread::sleep(Duration::from_millis(5));
            }
        } else {
            cmd.arg("--config").arg(&config).arg("--out").arg(&run);
        }
        let t = Instant::now();
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&run.display().to_string())
                && err.contains(&format!("pid {}", first.0.id())),
            "{err}"
        );
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "refused at once, not after training"
        );
    }
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    // The kernel released the lock with the process: the run resumes.
    let out = Command::new(env!("CARGO_BIN_EXE_mavtrack"))
        .args(["train", "--quiet", "--budget-updates", "200", "--resume"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
