//! Policy files that are damaged or crafted: every one is refused with an error (naming the
//! file and, for metadata, the field and its allowed range) and none makes the loader panic.
//! Truncations, flipped bytes, wrong dtypes and shapes, NaN weights, bad size lists and
//! out-of-range metadata; and the contract a loaded policy is checked against.

use mavtrack::config::Config;
use mavtrack::env::SimParams;
use mavtrack::nn::Mlp;
use mavtrack::rng::CounterRng;
use mavtrack::sac::policy::Policy;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-policy-file-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// A small policy for `c`'s environments written to a file named for `name`: the
/// environment parameters and the file.
fn saved_for(c: &Config, name: &str) -> (SimParams, PathBuf) {
    let sim = SimParams::from_config(c);
    let mut rng = CounterRng::new(7, 2);
    let actor = Mlp::new(&[sim.actor_obs_dim(), 16, 8], &mut || rng.uniform());
    let p = Policy::new(actor, &sim, [0.25, 0.25, 0.25, 1.0], Default::default());
    let path = tmp(&format!("{name}-valid.safetensors"));
    p.save(&path).unwrap();
    (sim, path)
}

/// A small valid policy for the default config, written to a file named for `test`; its bytes.
fn valid_file(test: &str) -> (PathBuf, Vec<u8>) {
    let sim = SimParams::from_config(&Config::default());
    let mut rng = CounterRng::new(7, 1);
    let actor = Mlp::new(&[sim.actor_obs_dim(), 16, 8], &mut || rng.uniform());
    let p = Policy::new(actor, &sim, [0.25, 0.25, 0.25, 1.0], Default::default());
    let path = tmp(&format!("{test}-valid.safetensors"));
    p.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

/// The header JSON and the data of a safetensors file.
fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        serde_json::from_slice(&bytes[8..8 + n]).unwrap(),
        bytes[8 + n..].to_vec(),
    )
}

fn join(header: &Value, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    [&(h.len() as u64).to_le_bytes()[..], &h, data].concat()
}

/// The file with its policy metadata changed by `edit`.
fn with_meta(bytes: &[u8], edit: impl FnOnce(&mut Value)) -> Vec<u8> {
    let (mut header, data) = split(bytes);
    let mut meta: Value =
        serde_json::from_str(header["__metadata__"]["mavtrack_policy"].as_str().unwrap()).unwrap();
    edit(&mut meta);
    header["__metadata__"]["mavtrack_policy"] = Value::String(meta.to_string());
    join(&header, &data)
}

/// Load `bytes` as a policy file; a panic fails the test with `what`.
fn load(bytes: &[u8], what: &str) -> Result<Policy, String> {
    let path =
        tmp(&format!("case-{:?}.safetensors", std::thread::current().id()).replace(['(', ')'], ""));
    std::fs::write(&path, bytes).unwrap();
    let path2: &Path = &path;
    match std::panic::catch_unwind(|| Policy::load(path2)) {
        Ok(r) => r.map_err(|e| format!("{e:#}")),
        Err(_) => panic!("Policy::load panicked on {what}"),
    }
}

fn refused(bytes: &[u8], what: &str, expect: &[&str]) {
    match load(bytes, what) {
        Ok(_) => panic!("{what}: accepted"),
        Err(e) => assert!(expect.iter().all(|x| e.contains(x)), "{what}: {e}"),
    }
}

/// A loaded policy must act: finite actions inside its scale.
fn acts_sanely(p: &mut Policy, what: &str) {
    let obs = vec![0.01f32; p.actor.input_dim()];
    let mut a = [0.0f32; 4];
    p.act(&obs, &mut a);
    let bound: Vec<f32> = p
        .meta
        .action_scale
        .iter()
        .zip(p.meta.action_trim)
        .map(|(s, t)| s + t.abs())
        .collect();
    assert!(
        a.iter()
            .zip(&bound)
            .all(|(x, b)| x.is_finite() && x.abs() <= *b),
        "{what}: action {a:?}"
    );
}

#[test]
fn truncated_and_byte_flipped_files_are_errors_never_panics() {
    let (_, good) = valid_file("truncated_and_byte_flipped_files_are_errors_never_panics");
    let mut p = load(&good, "the valid file").unwrap();
    acts_sanely(&mut p, "the valid file");
    for len in (0..good.len())
        .step_by(97)
        .chain([1, 7, 8, 9, good.len() - 1])
    {
        refused(
            &good[..len],
            &format!("truncated to {len} bytes"),
            &["case-"],
        );
    }
    // Flip bytes all over the header and at random in the data; a flip may leave a valid file
    // (inside a string, say), which must then still act sanely.
    let header_len = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut rng = CounterRng::new(11, 2);
    let mut accepted = 0;
    for k in 0..3000 {
        let i = if k < 2000 {
            k * header_len / 2000
        } else {
            (rng.uniform() * good.len() as f32) as usize % good.len()
        };
        let mut bad = good.clone();
        bad[i] ^= [0xFF, 0x01, 0x80, 0x20][k % 4];
        if let Ok(mut p) = load(&bad, &format!("byte {i} flipped")) {
            acts_sanely(&mut p, &format!("byte {i} flipped"));
            accepted += 1;
        }
    }
    assert!(accepted < 3000, "some flips must be refused");
}

#[test]
fn wrong_dtypes_shapes_and_non_finite_weights_are_refused() {
    let (_, good) = valid_file("wrong_dtypes_shapes_and_non_finite_weights_are_refused");
    let (header, data) = split(&good);
    for dtype in ["F64", "U8", "F16", "BF16", "I32"] {
        let mut h = header.clone();
        h["actor.l0.weight"]["dtype"] = Value::String(dtype.into());
        // F64 and I32 keep the byte count only with a changed shape; safetensors refuses a
        // mismatch itself, so halve the second dimension where the element is 8 bytes (the
        // default observation is 59 wide).
        if dtype == "F64" {
            h["actor.l0.weight"]["shape"] = serde_json::json!([59, 8]);
        }
        if dtype == "U8" {
            h["actor.l0.weight"]["shape"] = serde_json::json!([59 * 16 * 4]);
        }
        if dtype == "F16" || dtype == "BF16" {
            h["actor.l0.weight"]["shape"] = serde_json::json!([118, 16]);
        }
        refused(
            &join(&h, &data),
            &format!("dtype {dtype}"),
            &["actor.l0.weight"],
        );
    }
    let mut h = header.clone();
    h["actor.l1.bias"]["shape"] = serde_json::json!([4, 2]);
    refused(
        &join(&h, &data),
        "a reshaped bias",
        &["actor.l1.bias", "shape"],
    );
    // A NaN and an infinite weight.
    for (bits, name) in [
        (f32::NAN.to_bits(), "NaN"),
        (f32::INFINITY.to_bits(), "inf"),
    ] {
        let start = header["actor.l0.weight"]["data_offsets"][0]
            .as_u64()
            .unwrap() as usize;
        let mut d = data.clone();
        d[start + 40..start + 44].copy_from_slice(&bits.to_le_bytes());
        refused(&join(&header, &d), name, &["actor.l0.weight", "finite"]);
    }
}

#[test]
fn metadata_out_of_range_is_refused_naming_the_field() {
    let (_, good) = valid_file("metadata_out_of_range_is_refused_naming_the_field");
    type Edit = fn(&mut Value);
    let cases: [(&str, Edit, &[&str]); 16] = [
        (
            "actor_sizes = []",
            |m| m["actor_sizes"] = serde_json::json!([]),
            &["actor_sizes"],
        ),
        (
            "actor_sizes = [53]",
            |m| m["actor_sizes"] = serde_json::json!([53]),
            &["actor_sizes"],
        ),
        (
            "a zero-width layer",
            |m| m["actor_sizes"] = serde_json::json!([59, 0, 8]),
            &["actor_sizes", "[1, 8192]"],
        ),
        (
            "a width-49 input",
            |m| m["actor_sizes"] = serde_json::json!([49, 16, 8]),
            &["actor_sizes[0] = 49", "59"],
        ),
        (
            "a 6-wide head",
            |m| m["actor_sizes"] = serde_json::json!([59, 16, 6]),
            &["last width must be 8"],
        ),
        (
            "a huge layer",
            |m| m["actor_sizes"] = serde_json::json!([59, 1usize << 40, 8]),
            &["actor_sizes"],
        ),
        (
            "action_scale 1e30",
            |m| m["action_scale"][0] = serde_json::json!(1e30),
            &["action_scale[0]", "(0, 1]"],
        ),
        (
            "action_scale 0",
            |m| m["action_scale"][3] = serde_json::json!(0.0),
            &["action_scale[3]"],
        ),
        (
            "action_trim 5",
            |m| m["action_trim"][1] = serde_json::json!(5.0),
            &["action_trim[1]"],
        ),
        (
            "history_len 0",
            |m| m["history_len"] = serde_json::json!(0),
            &["history_len"],
        ),
        (
            "sampling_time -1",
            |m| m["sampling_time"] = serde_json::json!(-1.0),
            &["sampling_time"],
        ),
        (
            "max_body_rate 1e9",
            |m| m["max_body_rate"] = serde_json::json!(1e9),
            &["max_body_rate"],
        ),
        (
            "an unknown observation layout",
            |m| m["obs_layout"] = serde_json::json!("other/v9"),
            &["obs_layout"],
        ),
        (
            "an unknown action layout",
            |m| m["action_layout"] = serde_json::json!("other/v9"),
            &["action_layout"],
        ),
        (
            "no format version",
            |m| drop(m.as_object_mut().unwrap().remove("format_version")),
            &["format version none"],
        ),
        (
            "a newer format version",
            |m| m["format_version"] = serde_json::json!(2),
            &["format version 2", "reads version 1"],
        ),
    ];
    for (what, edit, expect) in cases {
        refused(&with_meta(&good, edit), what, expect);
    }
    // JSON null for a float (how serde writes NaN) and a missing field.
    refused(
        &with_meta(&good, |m| m["set_point"][0] = Value::Null),
        "set point NaN",
        &["metadata unreadable"],
    );
    refused(
        &with_meta(&good, |m| {
            drop(m.as_object_mut().unwrap().remove("sampling_time"))
        }),
        "no sampling time",
        &["sampling_time"],
    );
}

#[test]
fn a_policy_is_refused_by_a_config_it_was_not_trained_for_naming_key_and_values() {
    let (path, _) =
        valid_file("a_policy_is_refused_by_a_config_it_was_not_trained_for_naming_key_and_values");
    let p = Policy::load(&path).unwrap();
    type Edit = fn(&mut Config);
    let cases: [(Edit, &str); 5] = [
        (
            |c| c.dynamics.sampling_time = 0.04,
            "dynamics.sampling_time = 0.05 s but the config has 0.04 s",
        ),
        (
            |c| c.task.history_len = 10,
            "task.history_len = 15 but the config has 10",
        ),
        (
            |c| c.task.set_point = [1.0, 0.0, 0.0],
            "task.set_point = [0.75, 0.0, 0.0] m but the config has [1.0, 0.0, 0.0] m",
        ),
        (
            |c| c.dynamics.max_thrust_rate = 30.0,
            "dynamics.max_thrust_rate = 20 N/s but the config has 30 N/s",
        ),
        (|c| c.dynamics.nominal_mass = 2.0, "19.6 N"),
    ];
    for (edit, expect) in cases {
        let mut c = Config::default();
        c.eval.duration = 2.0;
        edit(&mut c);
        let err = p.fitted_sim(&c).unwrap_err().to_string();
        assert!(err.contains(expect), "{err}");
    }
    // The command line refuses it before the evaluation starts.
    let cfg = tmp("ts004.toml");
    let mut c = Config::default();
    c.dynamics.sampling_time = 0.04;
    c.task.episode_duration = 20.0;
    c.eval.duration = 40.0;
    std::fs::write(&cfg, toml::to_string(&c).unwrap()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mavtrack"))
        .args(["eval", "--quiet", "--runs", "1", "--out"])
        .arg(tmp("eval_out"))
        .arg("--config")
        .arg(&cfg)
        .arg("--policy")
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("dynamics.sampling_time = 0.05 s but the config has 0.04 s"),
        "{err}"
    );
}

/// A policy that reads the filter's estimates (`task.observe_filter`) records the filter's
/// gains and gravity, is refused with bad ones, runs on a config whose noise gives other gains
/// (the policy's own filter is run), and its contract names the six estimates after the
/// attitude and says how to run the filter.
#[test]
fn a_filtered_rates_policy_carries_its_filter_and_refuses_a_bad_one() {
    let mut c = Config::default();
    (c.task.observe_filter, c.task.filter_prior) = (true, [0.0, 0.0]); // the steady-state gain
    let (sim, path) = saved_for(&c, "filtered");
    let loaded = Policy::load(&path).unwrap();
    assert!(loaded.observes_filter());
    assert_eq!(loaded.actor.input_dim(), 3 * 15 + 3 + 6 + 5);
    let gains = [sim.filter_gain_d, sim.filter_gain_v, sim.filter_gain_b];
    assert!(gains.iter().all(|g| *g > 0.0), "{gains:?}");
    assert_eq!(loaded.meta.filter_gain, gains);

    let good = std::fs::read(&path).unwrap();
    type Edit = fn(&mut Value);
    let cases: [(&str, Edit, &[&str]); 4] = [
        (
            "a zero velocity gain",
            |m| m["filter_gain"][1] = serde_json::json!(0.0),
            &["filter_gain[1] (L_v) = 0", "(0, 1000000]"],
        ),
        (
            "a position gain above 1",
            |m| m["filter_gain"][0] = serde_json::json!(1.5),
            &["filter_gain[0] (L_d) = 1.5", "(0, 1]"],
        ),
        (
            "no gravity",
            |m| drop(m.as_object_mut().unwrap().remove("gravity")),
            &["gravity = 0"],
        ),
        (
            "the width of the layout without the filter",
            |m| m["actor_sizes"] = serde_json::json!([53, 16, 8]),
            &["actor_sizes[0] = 53", "= 59"],
        ),
    ];
    for (what, edit, expect) in cases {
        refused(&with_meta(&good, edit), what, expect);
    }

    // Another noise level gives the config other gains; the policy brings its own.
    let mut noisier = c.clone();
    noisier.task.noise_std = 0.01;
    let other = SimParams::from_config(&noisier);
    assert_ne!(other.filter_gain_v, sim.filter_gain_v);
    let err = loaded.check_compatible(&other).unwrap_err().to_string();
    assert!(err.contains("filter gain"), "{err}");
    let fitted = loaded.fitted_sim(&noisier).unwrap();
    assert_eq!(fitted.filter_gain_v, sim.filter_gain_v);
    // The sensor itself is part of the contract.
    let mut without = sim;
    without.observe_filter = 0;
    let err = loaded.check_compatible(&without).unwrap_err().to_string();
    assert!(err.contains("task.observe_filter = true"), "{err}");

    let names: Vec<String> = mavtrack::export::contract::observation(&loaded)
        .into_iter()
        .map(|e| e.name)
        .collect();
    assert_eq!(
        names[48..54],
        ["v_rel_x", "v_rel_y", "v_rel_z", "a_rel_x", "a_rel_y", "a_rel_z"]
    );
    assert_eq!(names[54], "thrust");
    let text = mavtrack::export::contract::describe(&loaded).join("\n");
    assert!(text.contains("Filter, per world axis"), "{text}");
    assert!(
        text.contains(&format!("L = [{}, {}, {}]", gains[0], gains[1], gains[2])),
        "{text}"
    );
    assert!(!text.contains("covariance P"), "no prior: {text}");
}

/// With a filter prior (`task.filter_prior`) the policy file records the covariance model the
/// time-varying gains follow, refuses a bad one by name, brings it to an evaluation config
/// without the prior, and its contract gives the covariance recursion.
#[test]
fn a_policy_with_a_filter_prior_carries_its_covariance_model() {
    let mut c = Config::default();
    (c.task.observe_filter, c.task.filter_prior) = (true, [0.5, 10.0]);
    let (sim, path) = saved_for(&c, "prior");
    let loaded = Policy::load(&path).unwrap();
    assert_eq!(
        loaded.meta.filter_covariance,
        [sim.filter_jerk_var, sim.filter_meas_var, 0.25, 100.0]
    );
    let good = std::fs::read(&path).unwrap();
    refused(
        &with_meta(&good, |m| {
            m["filter_covariance"][3] = serde_json::json!(-1.0)
        }),
        "a negative prior variance",
        &["filter_covariance[3] (prior acceleration variance) = -1"],
    );
    let mut plain = c.clone();
    plain.task.filter_prior = [0.0, 0.0];
    let err = loaded
        .check_compatible(&SimParams::from_config(&plain))
        .unwrap_err()
        .to_string();
    assert!(err.contains("filter covariance model"), "{err}");
    let fitted = loaded.fitted_sim(&plain).unwrap();
    assert_eq!(
        (fitted.filter_prior_v, fitted.filter_prior_b),
        (0.25, 100.0)
    );
    let text = mavtrack::export::contract::describe(&loaded).join("\n");
    assert!(
        text.contains("covariance P") && text.contains("diag(0.000009, 0.25, 100)"),
        "{text}"
    );
}
