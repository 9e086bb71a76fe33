//! `configs/default.toml` equals the defaults, `configs/paper.toml` differs from it in exactly
//! the keys of the paper's recipe, and every validation path names its field.

use mavtrack::config::{Config, ConfigError};

fn config_file(name: &str) -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    Config::load(&path).unwrap_or_else(|e| panic!("configs/{name} must load: {e}"))
}

#[test]
fn default_toml_equals_the_defaults() {
    let c = config_file("default.toml");
    assert_eq!(c, Config::default());
    assert_eq!(
        c.max_episode_steps(),
        400,
        "20 s training episodes (the test runs keep 40 s)"
    );
    assert_eq!(c.eval.duration, 40.0);
    // And it round-trips through TOML.
    let text = toml::to_string(&c).unwrap();
    assert_eq!(Config::from_toml_str(&text).unwrap(), c);
}

/// The paper's recipe is the default one with these keys changed, no more: a new difference
/// between the two recipes is a decision made here, not an accident of an edit.
#[test]
fn paper_toml_is_the_default_recipe_less_our_changes() {
    let paper = config_file("paper.toml");
    let keys: Vec<String> = Config::default()
        .diff(&paper)
        .into_iter()
        .map(|d| d.key)
        .collect();
    let expected = [
        "task.observe_command",
        "task.thrust_washout",
        "task.observe_attitude",
        "task.observe_filter",
        "task.filter_prior",
        "task.thrust_rate_mapping",
        "task.episode_duration",
        "target.stop_duration",
        "sac.actor_average_tau",
        "sac.action_scale",
        "sac.smooth_temporal",
        "sac.smooth_spatial",
        "task.far_spawn_fraction",
        "task.far_spawn_std",
        "train.num_envs",
        "sac.buffer_size",
        "sac.critic_observes_command",
        "sac.critic_layer_norm",
        "train.warmup_steps",
        "train.trim_policy",
        "domain.alpha",
        "domain.delay",
        "target.period_factor",
        "sac.actor_hidden",
        "sac.critic_hidden",
        "sac.batch_size",
        "train.budget_updates",
        "train.checkpoint_every_updates",
        "train.select_every_updates",
        "task.lost_distance",
        "target.amplitude_z",
        "sac.target_entropy",
        "train.members",
    ];
    let mut sorted_keys = keys.clone();
    sorted_keys.sort();
    let mut sorted_expected: Vec<String> = expected.iter().map(|k| k.to_string()).collect();
    sorted_expected.sort();
    assert_eq!(sorted_keys, sorted_expected);
    assert_eq!(paper.max_episode_steps(), 800, "Table I: 40 s");
    assert!(
        !paper.task.observe_command && !paper.sac.critic_observes_command,
        "paper eq. 6 and its critic input"
    );
}

/// The GPU recipe is the default one with the large-batch keys changed, no more.
#[test]
fn gpu_toml_is_the_default_recipe_at_large_batch() {
    let gpu = config_file("gpu.toml");
    let mut keys: Vec<String> = Config::default()
        .diff(&gpu)
        .into_iter()
        .map(|d| d.key)
        .collect();
    keys.sort();
    let mut expected = [
        "backend",
        "sac.batch_size",
        "sac.smooth_rows",
        "sac.buffer_size",
        "train.num_envs",
        "train.updates_per_step",
        "train.learner",
        "train.warmup_steps",
        "train.budget_updates",
        "train.eval_every_updates",
        "train.checkpoint_every_updates",
        "train.log_every_updates",
        "train.select_every_updates",
        "sac.actor_average_tau",
        "train.members",
    ];
    expected.sort();
    assert_eq!(keys, expected);
    assert_eq!(gpu.train.learner, mavtrack::config::Learner::Device);
}

fn expect_err(edit: impl FnOnce(&mut Config), field: &str) {
    let mut c = Config::default();
    edit(&mut c);
    let err = c
        .validate()
        .expect_err(&format!("{field} should be refused"));
    let msg = err.to_string();
    assert!(matches!(err, ConfigError::OutOfRange { .. }), "{msg}");
    assert!(
        msg.starts_with(field),
        "message {msg:?} should name {field}"
    );
    assert!(
        msg.contains("must be"),
        "message {msg:?} should give the allowed range"
    );
}

#[test]
fn every_validation_error_names_field_value_and_range() {
    expect_err(
        |c| c.dynamics.sampling_time = -0.05,
        "dynamics.sampling_time",
    );
    expect_err(
        |c| c.dynamics.sampling_time = f64::NAN,
        "dynamics.sampling_time",
    );
    expect_err(|c| c.dynamics.gravity = 0.0, "dynamics.gravity");
    expect_err(|c| c.dynamics.nominal_mass = -1.0, "dynamics.nominal_mass");
    expect_err(|c| c.dynamics.substeps = 0, "dynamics.substeps");
    expect_err(|c| c.dynamics.thrust_min = 0.0, "dynamics.thrust_min");
    expect_err(|c| c.dynamics.thrust_max = 0.05, "dynamics.thrust_max");
    expect_err(
        |c| c.dynamics.initial_thrust = 30.0,
        "dynamics.initial_thrust",
    );
    expect_err(|c| c.dynamics.max_body_rate = 0.0, "dynamics.max_body_rate");
    expect_err(
        |c| c.dynamics.max_thrust_rate = f64::INFINITY,
        "dynamics.max_thrust_rate",
    );
    expect_err(|c| c.domain.alpha = [1.4, 0.6], "domain.alpha");
    expect_err(|c| c.domain.alpha = [0.0, 1.0], "domain.alpha");
    expect_err(|c| c.domain.delay = [-0.01, 0.05], "domain.delay");
    expect_err(|c| c.domain.delay = [0.0, 0.25], "domain.delay"); // larger than the command buffer
    expect_err(|c| c.task.set_point = [0.3, 0.0, 0.0], "task.set_point"); // inside the keep-out radius
    expect_err(
        |c| c.task.set_point = [f64::NAN, 0.0, 0.0],
        "task.set_point[0]",
    );
    expect_err(|c| c.task.min_distance = 0.0, "task.min_distance");
    expect_err(|c| c.task.lost_distance = 0.2, "task.lost_distance");
    expect_err(|c| c.task.history_len = 0, "task.history_len");
    expect_err(|c| c.task.history_len = 1000, "task.history_len");
    expect_err(|c| c.task.noise_std = -0.1, "task.noise_std");
    expect_err(|c| c.task.spawn_std = -0.1, "task.spawn_std");
    expect_err(|c| c.task.spawn_box = -1.0, "task.spawn_box");
    expect_err(|c| c.task.initial_yaw = [1.0, 0.0], "task.initial_yaw");
    // The absolute thrust observed (no washout) has a mass-dependent equilibrium: no trim.
    expect_err(|c| c.task.thrust_washout = 0.0, "train.trim_policy");
    expect_err(|c| c.task.episode_duration = 0.0, "task.episode_duration");
    expect_err(|c| c.train.members = 0, "train.members");
    expect_err(|c| c.train.members = 17, "train.members");
    expect_err(|c| (c.train.members, c.seed) = (3, u32::MAX - 1500), "seed");
    expect_err(|c| c.task.episode_duration = 40.01, "task.episode_duration"); // not whole steps
    expect_err(|c| c.reward.beta = 0.0, "reward.beta");
    expect_err(|c| c.reward.k_v = -0.4, "reward.k_v");
    expect_err(|c| c.reward.k_u = -0.4, "reward.k_u");
    expect_err(
        |c| c.reward.collision_penalty = -10.0,
        "reward.collision_penalty",
    );
    expect_err(|c| c.reward.lost_penalty = -10.0, "reward.lost_penalty");
    expect_err(
        |c| c.sac.action_scale = [0.25, 0.0, 0.25, 0.5],
        "sac.action_scale",
    );
    expect_err(
        |c| c.sac.action_scale = [0.25, 0.25, 1.5, 0.5],
        "sac.action_scale",
    );
    expect_err(|c| c.sac.actor_average_tau = 0.0, "sac.actor_average_tau");
    expect_err(|c| c.sac.smooth_temporal = -1.0, "sac.smooth_temporal");
    expect_err(|c| c.sac.smooth_spatial_std = 0.0, "sac.smooth_spatial_std");
    expect_err(
        |c| c.sac.smooth_rows = 65,
        "sac.smooth_rows = 65: must be in [1, batch_size = 64]",
    );
    expect_err(
        |c| c.task.thrust_washout = -1.0,
        "task.thrust_washout = -1: must be in [0, 1000] s",
    );
    expect_err(
        |c| {
            // Each refused by its own name first.
            (c.task.observe_attitude, c.task.observe_filter) = (false, false);
            (c.task.observe_command, c.sac.critic_observes_command) = (false, true);
        },
        "sac.critic_observes_command = true: must be false unless task.observe_command = true",
    );
    expect_err(
        |c| (c.task.observe_command, c.task.observe_attitude) = (false, true),
        "task.observe_attitude = true: must be false unless task.observe_command = true",
    );
    expect_err(
        |c| (c.task.observe_attitude, c.task.observe_filter) = (false, true),
        "task.observe_filter = true: must be false unless task.observe_attitude = true",
    );
    expect_err(
        |c| (c.task.observe_filter, c.task.noise_std) = (true, 0.0),
        "task.noise_std = 0: must be > 0 with task.observe_filter = true",
    );
    expect_err(
        |c| c.task.filter_prior = [0.5, 0.0],
        "task.filter_prior = [0.5, 0.0]: must be [0, 0] (the steady-state gain from the start) or two stds in (0, 1000]",
    );
    expect_err(
        |c| c.task.filter_jerk_std = 0.0,
        "task.filter_jerk_std = 0: must be in (0, 10000] m/s^3",
    );
    expect_err(|c| c.target.weights.ramp = -1.0, "target.weights.ramp");
    expect_err(|c| c.target.weights.sinusoid = 0.0, "target.weights");
    expect_err(
        |c| c.target.amplitude_xy = [30.0, 1.0],
        "target.amplitude_xy",
    );
    expect_err(|c| c.target.amplitude_z = [0.0, 1.0], "target.amplitude_z");
    expect_err(
        |c| c.target.period_factor = [0.0, 15.0],
        "target.period_factor",
    );
    expect_err(|c| c.target.phase = [0.0, 100.0], "target.phase");
    expect_err(|c| c.target.ramp_speed = [1.0, 0.5], "target.ramp_speed");
    expect_err(|c| c.eval.alphas = vec![], "eval.alphas");
    expect_err(|c| c.eval.delays = vec![0.0, 0.5], "eval.delays");
    expect_err(
        |c| c.train.select_alphas = vec![-1.0],
        "train.select_alphas",
    );
    expect_err(|c| c.train.select_delays = vec![], "train.select_delays");
    expect_err(|c| c.train.select_runs = 0, "train.select_runs");
    expect_err(
        |c| c.sac.learning_rate_final = 0.0,
        "sac.learning_rate_final",
    );
    expect_err(
        |c| {
            c.sac.learning_rate_final = 0.5;
            c.train.learner = mavtrack::config::Learner::Device;
        },
        "sac.learning_rate_final",
    );
    expect_err(
        |c| {
            c.sac.learning_rate_final = 0.5;
            (c.train.budget_updates, c.train.budget_minutes) = (0, 10.0);
        },
        "sac.learning_rate_final",
    );
    expect_err(|c| c.sac.n_step = 0, "sac.n_step");
    expect_err(
        |c| {
            c.sac.n_step = 3;
            c.train.learner = mavtrack::config::Learner::Device;
        },
        "sac.n_step",
    );
    expect_err(
        |c| {
            c.train.select_fast_alphas = vec![1.0];
            c.train.select_fast_delays = vec![];
        },
        "train.select_fast_delays",
    );
    expect_err(
        |c| {
            c.train.select_fast_alphas = vec![0.0];
            c.train.select_fast_delays = vec![0.0];
        },
        "train.select_fast_alphas",
    );
    expect_err(
        |c| c.target.stop_probability = 1.5,
        "target.stop_probability",
    );
    expect_err(|c| c.target.stop_duration = -1.0, "target.stop_duration");
}

#[test]
fn unknown_and_missing_fields_are_parse_errors_that_name_them() {
    let text = toml::to_string(&Config::default()).unwrap();
    let typo = text.replace("k_v = ", "kv = ");
    let msg = Config::from_toml_str(&typo).unwrap_err().to_string();
    assert!(msg.contains("kv"), "{msg}");
    let bad_type = text.replace("history_len = 15", "history_len = -3");
    assert!(Config::from_toml_str(&bad_type)
        .unwrap_err()
        .to_string()
        .contains("history_len"));
    let bad_model = text.replace("model = \"paper\"", "model = \"nope\"");
    assert!(Config::from_toml_str(&bad_model)
        .unwrap_err()
        .to_string()
        .contains("nope"));
    // The thrust-rate mapping names its allowed values; the key it replaced is unknown.
    let mapping = "thrust_rate_mapping = \"relative_above_hover\"";
    assert!(text.contains(mapping));
    let msg = Config::from_toml_str(&text.replace(mapping, "thrust_rate_mapping = \"quadratic\""))
        .unwrap_err()
        .to_string();
    assert!(
        [
            "thrust_rate_mapping",
            "quadratic",
            "absolute",
            "relative_above_hover"
        ]
        .iter()
        .all(|w| msg.contains(w)),
        "{msg}"
    );
    let msg = Config::from_toml_str(&text.replace(mapping, "relative_thrust_rate = true"))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("relative_thrust_rate"), "{msg}");
}

#[test]
fn the_cli_refuses_a_bad_config_with_the_field_name() {
    let dir = std::env::temp_dir().join(format!("mavtrack-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.toml");
    let text = toml::to_string(&Config::default())
        .unwrap()
        .replace("sampling_time = 0.05", "sampling_time = -0.05");
    std::fs::write(&p, text).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mavtrack"))
        .args(["config", "--config"])
        .arg(&p)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("dynamics.sampling_time = -0.05: must be in (0, 1] s"),
        "{err}"
    );
    assert!(!err.contains("panicked"));
}

/// The evaluation cell (alpha 1, no delay) of `c` as the test set flies it, and as the
/// training-distribution evaluation flies it.
fn test_and_training_cells(c: &Config) -> (Config, Config) {
    let mut on_training = c.clone();
    on_training.evaluate_on_training_distribution();
    (
        mavtrack::eval::cell_config(c, 1.0, 0.0),
        mavtrack::eval::cell_config(&on_training, 1.0, 0.0),
    )
}

/// The test set's lost-target distance is its own key: a recipe that trains with the target
/// lost farther away still counts lost test runs at the authors' 10 m; the training-distribution
/// evaluation takes the training's; a file written before the key existed reads as 10 m; a
/// distance inside the keep-out radius is refused by name.
#[test]
fn evaluation_cells_count_a_lost_target_at_the_test_sets_distance() {
    let mut c = Config::default();
    c.task.lost_distance = 20.0;
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(test.task.lost_distance, 10.0);
    assert_eq!(training.task.lost_distance, 20.0);
    let text = std::fs::read_to_string("configs/default.toml")
        .unwrap()
        .replace(
            "lost_distance = 10.0            # a test run",
            "# a test run",
        );
    let old: Config = toml::from_str(&text).unwrap();
    assert_eq!(old.eval.lost_distance, 10.0);
    expect_err(|c| c.eval.lost_distance = 0.3, "eval.lost_distance");
}

/// The test set's spawn noise is its own key: a training recipe that spawns the target
/// farther away leaves the evaluation cells at Table I's 0.1 m; the training-distribution
/// evaluation takes the training's; a file written before the key existed reads as 0.1 m.
#[test]
fn evaluation_cells_spawn_the_target_with_the_test_sets_noise() {
    let mut c = Config::default();
    c.task.spawn_std = 1.5;
    assert_eq!(c.eval.spawn_std, 0.1);
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(test.task.spawn_std, 0.1);
    assert_eq!(training.task.spawn_std, 1.5);
    let text = toml::to_string(&Config::default()).unwrap();
    let at = text.find("[eval]").expect("an [eval] table");
    let (head, eval) = text.split_at(at);
    assert!(eval.contains("spawn_std = 0.1\n"));
    let old = format!("{head}{}", eval.replace("spawn_std = 0.1\n", ""));
    let parsed = Config::from_toml_str(&old).unwrap();
    assert_eq!(parsed, Config::default());
    expect_err(|c| c.eval.spawn_std = -1.0, "eval.spawn_std");
}

/// The far spawn is the training's alone: no evaluation cell draws it, on the test set or the
/// training distribution (the far-start suite is the evaluation's far spawn); a file without
/// its keys reads as no far spawn; the fraction is a probability and the std a length.
#[test]
fn the_far_spawn_is_the_trainings_and_older_files_have_none() {
    let mut c = Config::default();
    c.task.far_spawn_fraction = 0.25;
    c.task.far_spawn_std = 1.0;
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(test.task.far_spawn_fraction, 0.0);
    assert_eq!(training.task.far_spawn_fraction, 0.0);
    assert_eq!(training.task.spawn_std, c.task.spawn_std);
    let text = toml::to_string(&c).unwrap();
    let old = without_keys(&text, "far_spawn_");
    let parsed = Config::from_toml_str(&old).unwrap();
    assert_eq!(
        (parsed.task.far_spawn_fraction, parsed.task.far_spawn_std),
        (0.0, 0.0)
    );
    for v in [1.5, -0.1, f64::NAN] {
        expect_err(|c| c.task.far_spawn_fraction = v, "task.far_spawn_fraction");
    }
    expect_err(
        |c| c.task.far_spawn_fraction = 2.0,
        "task.far_spawn_fraction = 2: must be in [0, 1]",
    );
    expect_err(|c| c.task.far_spawn_std = -1.0, "task.far_spawn_std");
}

/// `text` (TOML) without its lines that start with `prefix`, as a file written before those
/// keys existed; there must have been some.
/// The inner box is the training's alone: no evaluation cell draws it; a file without its keys
/// reads as one box; the fraction is a probability and the ranges are refused by name.
#[test]
fn the_inner_box_is_the_trainings_and_older_files_have_none() {
    let mut c = Config::default();
    c.domain.inner_fraction = 0.5;
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(test.domain.inner_fraction, 0.0);
    assert_eq!(training.domain.inner_fraction, 0.0);
    let text = toml::to_string(&c).unwrap();
    let old = without_keys(&text, "inner_");
    let parsed = Config::from_toml_str(&old).unwrap();
    assert_eq!(parsed.domain.inner_fraction, 0.0);
    assert_eq!(
        (parsed.domain.inner_alpha, parsed.domain.inner_delay),
        ([0.6, 1.4], [0.0, 0.05])
    );
    for v in [1.5, -0.1, f64::NAN] {
        expect_err(|c| c.domain.inner_fraction = v, "domain.inner_fraction");
    }
    expect_err(|c| c.domain.inner_alpha = [1.4, 0.6], "domain.inner_alpha");
    expect_err(|c| c.domain.inner_alpha = [0.0, 1.0], "domain.inner_alpha");
    expect_err(|c| c.domain.inner_delay = [0.0, 0.5], "domain.inner_delay");
}

fn without_keys(text: &str, prefix: &str) -> String {
    let old: String = text
        .lines()
        .filter(|l| !l.starts_with(prefix))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(old.len(), text.len(), "the {prefix} keys were written");
    old
}

/// A file written before `sac.n_step` existed trains with one-step returns.
#[test]
fn a_file_without_n_step_reads_as_one_step_returns() {
    let mut c = Config::default();
    c.sac.n_step = 3;
    let old = without_keys(&toml::to_string(&c).unwrap(), "n_step");
    assert_eq!(Config::from_toml_str(&old).unwrap().sac.n_step, 1);
}

/// The test set draws its sinusoids' k its own way: a recipe that trains with log-uniform k
/// is tested on Table I's uniform draw; the training-distribution evaluation takes the
/// training's; a file without the keys reads as uniform.
#[test]
fn evaluation_cells_draw_k_the_test_sets_way() {
    use mavtrack::config::PeriodDraw;
    let mut c = Config::default();
    c.target.period_draw = PeriodDraw::LogUniform;
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(test.target.period_draw, PeriodDraw::Uniform);
    assert_eq!(training.target.period_draw, PeriodDraw::LogUniform);
    let old = without_keys(&toml::to_string(&c).unwrap(), "period_draw");
    let parsed = Config::from_toml_str(&old).unwrap();
    assert_eq!(parsed.target.period_draw, PeriodDraw::Uniform);
    assert_eq!(parsed.eval.period_draw, PeriodDraw::Uniform);
}

/// The test set's sinusoid amplitudes are its own keys: a recipe that trains on other
/// amplitudes leaves the evaluation cells at Table I's [1, 30] m; the training-distribution
/// evaluation takes the training's; a file written before the keys existed reads as [1, 30] m;
/// a zero lower bound is refused by name.
#[test]
fn evaluation_cells_draw_the_test_sets_amplitudes() {
    let mut c = Config::default();
    c.target.amplitude_xy = [2.0, 5.0];
    c.target.amplitude_z = [1.0, 4.0];
    let (test, training) = test_and_training_cells(&c);
    assert_eq!(
        (test.target.amplitude_xy, test.target.amplitude_z),
        ([1.0, 30.0], [1.0, 30.0])
    );
    assert_eq!(
        (training.target.amplitude_xy, training.target.amplitude_z),
        ([2.0, 5.0], [1.0, 4.0])
    );
    let text = toml::to_string(&Config::default()).unwrap();
    let at = text.find("[eval]").expect("an [eval] table");
    let (head, eval) = text.split_at(at);
    let old = without_keys(eval, "amplitude_");
    let parsed = Config::from_toml_str(&format!("{head}{old}")).unwrap();
    assert_eq!(parsed, Config::default());
    expect_err(|c| c.eval.amplitude_z = [0.0, 30.0], "eval.amplitude_z");
    expect_err(|c| c.eval.amplitude_xy = [30.0, 1.0], "eval.amplitude_xy");
}

/// The device learner takes the default recipe's layer-normalised critics.
#[test]
fn the_device_learner_takes_layer_normalised_critics() {
    let mut c = Config::default();
    assert!(c.sac.critic_layer_norm);
    c.train.learner = mavtrack::config::Learner::Device;
    c.validate().unwrap();
}

/// A file without `sac.critic_layer_norm` reads as plain critics.
#[test]
fn a_file_without_critic_layer_norm_reads_as_plain_critics() {
    let mut c = Config::default();
    c.sac.critic_layer_norm = true;
    let text = toml::to_string(&c).unwrap();
    assert!(Config::from_toml_str(&text).unwrap().sac.critic_layer_norm);
    let parsed = Config::from_toml_str(&without_keys(&text, "critic_layer_norm")).unwrap();
    assert!(!parsed.sac.critic_layer_norm);
}

/// A file without `task.observe_attitude` reads as the attitude unobserved.
#[test]
fn a_file_without_observe_attitude_reads_as_unobserved() {
    let mut c = Config::default();
    c.task.observe_attitude = true;
    c.task.observe_filter = false; // it needs the attitude
    let text = toml::to_string(&c).unwrap();
    assert!(Config::from_toml_str(&text).unwrap().task.observe_attitude);
    let parsed = Config::from_toml_str(&without_keys(&text, "observe_attitude")).unwrap();
    assert!(!parsed.task.observe_attitude);
}

/// A file without `task.observe_filter` and `task.filter_jerk_std` reads as no filter, its
/// jerk std at our LQG's 1 m/s^3.
#[test]
fn a_file_without_the_filter_keys_reads_as_no_filter() {
    let mut c = Config::default();
    (c.task.observe_filter, c.task.filter_jerk_std) = (true, 3.0);
    let text = toml::to_string(&c).unwrap();
    let parsed = Config::from_toml_str(&text).unwrap();
    assert!(parsed.task.observe_filter && parsed.task.filter_jerk_std == 3.0);
    let text = without_keys(&without_keys(&text, "observe_filter"), "filter_jerk_std");
    let parsed = Config::from_toml_str(&text).unwrap();
    assert!(!parsed.task.observe_filter);
    assert_eq!(parsed.task.filter_jerk_std, 1.0);
}

/// A file without `task.error_clip` reads as no clip; a negative or non-finite clip is refused
/// by name.
#[test]
fn a_file_without_error_clip_reads_as_no_clip() {
    let mut c = Config::default();
    c.task.error_clip = 3.0;
    let text = toml::to_string(&c).unwrap();
    let parsed = Config::from_toml_str(&without_keys(&text, "error_clip")).unwrap();
    assert_eq!(parsed.task.error_clip, 0.0);
    expect_err(
        |c| c.task.error_clip = -1.0,
        "task.error_clip = -1: must be in [0, 1000] m",
    );
    expect_err(|c| c.task.error_clip = f64::NAN, "task.error_clip");
}
