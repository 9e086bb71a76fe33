//! `configs/paper.toml` equals the defaults, and every validation path names its field.

use mavtrack::config::{Config, ConfigError};

#[test]
fn paper_toml_equals_the_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml");
    let c = Config::load(&path).expect("paper.toml must load");
    assert_eq!(c, Config::default());
    assert_eq!(c.max_episode_steps(), 400, "20 s training episodes (Table I: 40 s, 800 steps; the test runs keep 40 s)");
    assert_eq!(c.eval.duration, 40.0);
    // And it round-trips through TOML.
    let text = toml::to_string(&c).unwrap();
    assert_eq!(Config::from_toml_str(&text).unwrap(), c);
}

fn expect_err(edit: impl FnOnce(&mut Config), field: &str) {
    let mut c = Config::default();
    edit(&mut c);
    let err = c.validate().expect_err(&format!("{field} should be refused"));
    let msg = err.to_string();
    assert!(matches!(err, ConfigError::OutOfRange { .. }), "{msg}");
    assert!(msg.starts_with(field), "message {msg:?} should name {field}");
    assert!(msg.contains("must be"), "message {msg:?} should give the allowed range");
}

#[test]
fn every_validation_error_names_field_value_and_range() {
    expect_err(|c| c.dynamics.sampling_time = -0.05, "dynamics.sampling_time");
    expect_err(|c| c.dynamics.sampling_time = f64::NAN, "dynamics.sampling_time");
    expect_err(|c| c.dynamics.gravity = 0.0, "dynamics.gravity");
    expect_err(|c| c.dynamics.nominal_mass = -1.0, "dynamics.nominal_mass");
    expect_err(|c| c.dynamics.substeps = 0, "dynamics.substeps");
    expect_err(|c| c.dynamics.thrust_min = 0.0, "dynamics.thrust_min");
    expect_err(|c| c.dynamics.thrust_max = 0.05, "dynamics.thrust_max");
    expect_err(|c| c.dynamics.initial_thrust = 30.0, "dynamics.initial_thrust");
    expect_err(|c| c.dynamics.max_body_rate = 0.0, "dynamics.max_body_rate");
    expect_err(|c| c.dynamics.max_thrust_rate = f64::INFINITY, "dynamics.max_thrust_rate");
    expect_err(|c| c.domain.alpha = [1.4, 0.6], "domain.alpha");
    expect_err(|c| c.domain.alpha = [0.0, 1.0], "domain.alpha");
    expect_err(|c| c.domain.delay = [-0.01, 0.05], "domain.delay");
    expect_err(|c| c.domain.delay = [0.0, 0.25], "domain.delay"); // larger than the command buffer
    expect_err(|c| c.task.set_point = [0.3, 0.0, 0.0], "task.set_point"); // inside the keep-out radius
    expect_err(|c| c.task.set_point = [f64::NAN, 0.0, 0.0], "task.set_point[0]");
    expect_err(|c| c.task.min_distance = 0.0, "task.min_distance");
    expect_err(|c| c.task.lost_distance = 0.2, "task.lost_distance");
    expect_err(|c| c.task.history_len = 0, "task.history_len");
    expect_err(|c| c.task.history_len = 1000, "task.history_len");
    expect_err(|c| c.task.noise_std = -0.1, "task.noise_std");
    expect_err(|c| c.task.spawn_std = -0.1, "task.spawn_std");
    expect_err(|c| c.task.spawn_box = -1.0, "task.spawn_box");
    expect_err(|c| c.task.initial_yaw = [1.0, 0.0], "task.initial_yaw");
    expect_err(|c| c.task.initial_thrust_spread = 1.0, "task.initial_thrust_spread");
    expect_err(|c| c.task.initial_thrust_spread = -0.1, "task.initial_thrust_spread");
    expect_err(
        |c| {
            c.task.initial_thrust_spread = 0.4;
            c.dynamics.initial_thrust = 15.0; // 15 (1 + 0.4) N > thrust_max
        },
        "task.initial_thrust_spread",
    );
    expect_err(|c| c.task.episode_duration = 0.0, "task.episode_duration");
    expect_err(|c| c.task.episode_duration = 40.01, "task.episode_duration"); // not whole steps
    expect_err(|c| c.reward.beta = 0.0, "reward.beta");
    expect_err(|c| c.reward.k_v = -0.4, "reward.k_v");
    expect_err(|c| c.reward.k_u = -0.4, "reward.k_u");
    expect_err(|c| c.reward.collision_penalty = -10.0, "reward.collision_penalty");
    expect_err(|c| c.reward.lost_penalty = -10.0, "reward.lost_penalty");
    expect_err(|c| c.sac.action_scale = [0.25, 0.0, 0.25, 0.5], "sac.action_scale");
    expect_err(|c| c.sac.action_scale = [0.25, 0.25, 1.5, 0.5], "sac.action_scale");
    expect_err(|c| c.sac.actor_average_tau = 0.0, "sac.actor_average_tau");
    expect_err(|c| c.sac.smooth_temporal = -1.0, "sac.smooth_temporal");
    expect_err(|c| c.sac.smooth_spatial_std = 0.0, "sac.smooth_spatial_std");
    expect_err(|c| c.sac.smooth_rows = 257, "sac.smooth_rows = 257: must be in [1, batch_size = 256]");
    expect_err(|c| c.task.thrust_washout = -1.0, "task.thrust_washout = -1: must be in [0, 1000] s");
    expect_err(|c| (c.task.observe_command, c.sac.critic_observes_command) = (false, true), "sac.critic_observes_command = true: must be false unless task.observe_command = true");
    expect_err(|c| c.target.weights.ramp = -1.0, "target.weights.ramp");
    expect_err(|c| c.target.weights.sinusoid = 0.0, "target.weights");
    expect_err(|c| c.target.amplitude_xy = [30.0, 1.0], "target.amplitude_xy");
    expect_err(|c| c.target.amplitude_z = [0.0, 1.0], "target.amplitude_xy / amplitude_z");
    expect_err(|c| c.target.period_factor = [0.0, 15.0], "target.period_factor");
    expect_err(|c| c.target.phase = [0.0, 100.0], "target.phase");
    expect_err(|c| c.target.ramp_speed = [1.0, 0.5], "target.ramp_speed");
    expect_err(|c| c.target.stop_probability = 1.5, "target.stop_probability");
    expect_err(|c| c.target.stop_duration = -1.0, "target.stop_duration");
}

#[test]
fn unknown_and_missing_fields_are_parse_errors_that_name_them() {
    let text = toml::to_string(&Config::default()).unwrap();
    let typo = text.replace("k_v = ", "kv = ");
    let msg = Config::from_toml_str(&typo).unwrap_err().to_string();
    assert!(msg.contains("kv"), "{msg}");
    let bad_type = text.replace("history_len = 15", "history_len = -3");
    assert!(Config::from_toml_str(&bad_type).unwrap_err().to_string().contains("history_len"));
    let bad_model = text.replace("model = \"paper\"", "model = \"nope\"");
    assert!(Config::from_toml_str(&bad_model).unwrap_err().to_string().contains("nope"));
    // The thrust-rate mapping names its allowed values; the key it replaced is unknown.
    let mapping = "thrust_rate_mapping = \"relative_above_hover\"";
    assert!(text.contains(mapping));
    let msg = Config::from_toml_str(&text.replace(mapping, "thrust_rate_mapping = \"quadratic\"")).unwrap_err().to_string();
    assert!(["thrust_rate_mapping", "quadratic", "absolute", "relative_above_hover"].iter().all(|w| msg.contains(w)), "{msg}");
    let msg = Config::from_toml_str(&text.replace(mapping, "relative_thrust_rate = true")).unwrap_err().to_string();
    assert!(msg.contains("relative_thrust_rate"), "{msg}");
}

#[test]
fn the_cli_refuses_a_bad_config_with_the_field_name() {
    let dir = std::env::temp_dir().join(format!("mavtrack-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.toml");
    let text = toml::to_string(&Config::default()).unwrap().replace("sampling_time = 0.05", "sampling_time = -0.05");
    std::fs::write(&p, text).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mavtrack")).args(["config", "--config"]).arg(&p).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("dynamics.sampling_time = -0.05: must be in (0, 1] s"), "{err}");
    assert!(!err.contains("panicked"));
}

#[test]
fn an_older_config_resumes_with_new_keys_at_their_defaults() {
    let text = toml::to_string(&Config::default()).unwrap();
    let old: String = text.lines().filter(|l| !l.starts_with("rate_gain") && !l.starts_with("backend")).collect::<Vec<_>>().join("\n");
    assert!(Config::from_toml_str(&old).is_err(), "the strict parser refuses missing keys");
    let (c, filled) = Config::from_toml_str_filling_defaults(&old).unwrap();
    assert_eq!(c, Config::default());
    assert_eq!(filled, vec!["backend".to_string(), "dynamics.rate_gain".to_string()]);
    // A key whose arrival changed the behaviour gets the old behaviour, not the default.
    let pre_average: String = text.lines().filter(|l| !l.starts_with("actor_average_tau")).collect::<Vec<_>>().join("\n");
    let (c, filled) = Config::from_toml_str_filling_defaults(&pre_average).unwrap();
    assert_eq!(c.sac.actor_average_tau, 1.0, "a run from before the averaged actor deploys the live actor");
    assert_ne!(Config::default().sac.actor_average_tau, 1.0);
    assert_eq!(filled, vec!["sac.actor_average_tau".to_string()]);
    let pre_smooth: String = text.lines().filter(|l| !l.starts_with("smooth_temporal") && !l.starts_with("smooth_spatial =")).collect::<Vec<_>>().join("\n");
    let (c, filled) = Config::from_toml_str_filling_defaults(&pre_smooth).unwrap();
    assert_eq!((c.sac.smooth_temporal, c.sac.smooth_spatial), (0.0, 0.0), "a run from before the smoothness terms goes on without them");
    assert!(Config::default().sac.smooth_temporal > 0.0 && Config::default().sac.smooth_spatial > 0.0);
    assert_eq!(filled.len(), 2);
    let pre_command: String = text.lines().filter(|l| !l.starts_with("observe_command") && !l.starts_with("thrust_washout") && !l.starts_with("critic_observes_command")).collect::<Vec<_>>().join("\n");
    let (c, filled) = Config::from_toml_str_filling_defaults(&pre_command).unwrap();
    assert!(!c.task.observe_command && Config::default().task.observe_command, "a run from before the command state goes on without it");
    assert!(!c.sac.critic_observes_command && Config::default().sac.critic_observes_command, "and with the paper's critic input");
    assert_eq!(filled, vec!["sac.critic_observes_command".to_string(), "task.observe_command".to_string(), "task.thrust_washout".to_string()]);
    let pre_critic: String = text.lines().filter(|l| !l.starts_with("critic_observes_command")).collect::<Vec<_>>().join("\n");
    let (c, filled) = Config::from_toml_str_filling_defaults(&pre_critic).unwrap();
    assert!(c.task.observe_command && !c.sac.critic_observes_command, "a run from before the critic's command input (runs J, L) goes on without it");
    assert_eq!(filled, vec!["sac.critic_observes_command".to_string()]);
    let pre_washout: String = text.lines().filter(|l| !l.starts_with("thrust_washout")).collect::<Vec<_>>().join("\n");
    let (c, filled) = Config::from_toml_str_filling_defaults(&pre_washout).unwrap();
    assert!(c.task.observe_command && c.task.thrust_washout == 0.0, "a run from before the washout (run J) goes on observing the absolute thrust");
    assert!(Config::default().task.thrust_washout > 0.0);
    assert_eq!(filled, vec!["task.thrust_washout".to_string()]);
    let typo = text.replace("k_v = ", "kv = ");
    assert!(Config::from_toml_str_filling_defaults(&typo).is_err(), "unknown keys are still refused");
}
