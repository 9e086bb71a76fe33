//! The command line on bad input and hostile surroundings: a closed stdout, sizes beyond the
//! machine's memory, malformed action and initial-state files. Each ends with a clear error
//! (exit code 2) or, for a closed pipe, quietly, and never with a panic or an abort.

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-cli-errors-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mavtrack"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// Exit code 2 with every `expect` in the error and no panic.
fn fails_with(out: Output, expect: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(expect.iter().all(|x| err.contains(x)), "{err}");
}

#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_every_printing_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let policy = "policies/default.safetensors";
    let commands: [&[&str]; 3] = [&["probe", "--policy", policy], &["config"], &["info"]];
    for args in commands {
        // The reading end is closed before the command writes anything.
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = bin()
            .args(args)
            .stdout(Stdio::from(writer))
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("panicked") && !err.contains("Broken pipe"),
            "{args:?}: {err}"
        );
        assert!(
            out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
            "{args:?}: {:?} {err}",
            out.status
        );
    }
}

#[test]
fn a_batch_beyond_the_available_memory_is_refused_naming_size_and_limit() {
    let out = bin()
        .args([
            "rollout",
            "--policy",
            "zero",
            "--envs",
            "1000000000",
            "--steps",
            "1",
        ])
        .output()
        .unwrap();
    fails_with(
        out,
        &[
            "a batch of 1000000000 environments needs",
            "GiB of memory, but",
            "is available",
        ],
    );
}

fn replay(actions: &str, init: &str) -> Output {
    static CASE: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = CASE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let (a, i) = (
        tmp(&format!("actions{k}.csv")),
        tmp(&format!("init{k}.json")),
    );
    std::fs::write(&a, actions).unwrap();
    std::fs::write(&i, init).unwrap();
    bin()
        .args(["rollout", "--init"])
        .arg(&i)
        .arg("--actions")
        .arg(&a)
        .arg("--out")
        .arg(tmp(&format!("states{k}.csv")))
        .output()
        .unwrap()
}

const INIT: &str = r#"{"p": [0, 0, 1], "quaternion": [1, 0, 0, 0], "thrust": 9.8, "alpha": 1.0, "delay": 0.0,
    "target": {"family": "fixed", "p0": [0.75, 0, 1]}}"#;

#[test]
fn malformed_actions_files_are_errors_naming_row_column_and_range() {
    // No header: the first action would be lost as a header.
    fails_with(
        replay("0.1,0,0,0\n0,0,0,0\n", INIT),
        &["row 1", "0.1,0,0,0", "header a0,a1,a2,a3"],
    );
    // A value outside [-1, 1] is not clamped.
    fails_with(
        replay("a0,a1,a2,a3\n0,0,0,0\n0,1.5,0,0\n", INIT),
        &["row 3, column a1 = 1.5", "[-1, 1]"],
    );
    fails_with(
        replay("a0,a1,a2,a3\n0,0,0,-3\n", INIT),
        &["row 2, column a3 = -3"],
    );
    // Not a number, too few columns, no rows at all, an empty file.
    fails_with(
        replay("a0,a1,a2,a3\n0,x,0,0\n", INIT),
        &["row 2, column a1", "\"x\" is not a number"],
    );
    fails_with(replay("a0,a1,a2,a3\n0,0,0\n", INIT), &["row 2"]);
    fails_with(
        replay("a0,a1,a2,a3\n", INIT),
        &["no actions after the header"],
    );
    fails_with(replay("", INIT), &["row 1", "header a0,a1,a2,a3"]);
    // The good file replays.
    let out = replay("a0,a1,a2,a3\n0,0,0,0\n0.5,-1,1,0\n", INIT);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("replayed 2 steps"));
}

#[test]
fn initial_states_outside_their_ranges_are_errors_naming_the_field() {
    let acts = "a0,a1,a2,a3\n0,0,0,0\n";
    let cases = [
        (
            INIT.replace("[0, 0, 1]", "[1e300, 0, 0]"),
            "p[0] = 1e300: must be in [-1000, 1000] m",
        ),
        (INIT.replace("[0, 0, 1]", "[0, 0, 5000]"), "p[2] = 5000"),
        (
            INIT.replace("\"p\": [0, 0, 1]", "\"p\": [0, 0, 1], \"v\": [0, 1e39, 0]"),
            "v[1] = 1e39",
        ),
        (
            INIT.replace(
                "\"p0\": [0.75, 0, 1]",
                "\"p0\": [0.75, 0, 1], \"velocity\": [0, 0, -1e20]",
            ),
            "target.velocity[2]",
        ),
        (
            INIT.replace(
                "\"p0\": [0.75, 0, 1]",
                "\"p0\": [0.75, 0, 1], \"frequency\": [1e9, 0, 0]",
            ),
            "target.frequency",
        ),
        (
            INIT.replace("\"thrust\": 9.8", "\"thrust\": 1e300"),
            "thrust = 1e300",
        ),
    ];
    for (init, expect) in cases {
        fails_with(replay(acts, &init), &[expect]);
    }
}

/// On a headless machine (no XDG_RUNTIME_DIR, no Wayland) the adapter probe prints nothing but
/// the command's own output.
#[test]
fn a_headless_adapter_probe_prints_no_display_noise() {
    let out = bin()
        .arg("info")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
}
