//! Training loop: seeded reproducibility, checkpoint round trip and resume, the policy file,
//! and a short learning test on an easy setting.

use mavtrack::config::Config;
use mavtrack::sac::policy::Policy;
use mavtrack::train::metrics::MetricsRow;
use mavtrack::train::{evaluate, train, TrainOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use crate::common::{self, tiny_config};

/// The trained actor's parameters (the policy file's metadata holds wall-clock provenance).
fn actor_params(out: &Path) -> Vec<f32> {
    Policy::load(&out.join("policy.safetensors"))
        .unwrap()
        .actor
        .params
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mavtrack-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, resume: bool, session: Option<u64>) -> TrainOptions {
    TrainOptions {
        out: out.to_path_buf(),
        resume,
        progress: false,
        session_updates: session,
    }
}

#[test]
fn seeded_runs_are_bit_for_bit_reproducible() {
    let c = tiny_config();
    let (a, b) = (dir("repro-a"), dir("repro-b"));
    let stop = AtomicBool::new(false);
    let sa = train(&c, &opts(&a, false, None), &stop).unwrap();
    let sb = train(&c, &opts(&b, false, None), &stop).unwrap();
    assert_eq!(sa.progress.updates, 300);
    assert_eq!(sa.progress.env_steps, sb.progress.env_steps);
    assert_eq!(actor_params(&a), actor_params(&b));
    let (ma, mb) = (
        common::metrics_without_timing(&a),
        common::metrics_without_timing(&b),
    );
    assert_eq!(ma, mb);
    assert_eq!(ma.len(), 1 + 300 / 50);
    // Another seed trains another policy.
    let mut c2 = c.clone();
    c2.seed = 1;
    let d = dir("repro-c");
    train(&c2, &opts(&d, false, None), &stop).unwrap();
    assert_ne!(actor_params(&a), actor_params(&d));
}

/// `train.threads` says where a session runs, not what it computes: one thread and two give
/// the same run bit for bit.
#[test]
fn the_thread_count_does_not_change_a_run() {
    let mut c = tiny_config();
    let stop = AtomicBool::new(false);
    let mut params = Vec::new();
    for threads in [1, 2] {
        c.train.threads = threads;
        let out = dir(&format!("threads-{threads}"));
        train(&c, &opts(&out, false, None), &stop).unwrap();
        params.push((actor_params(&out), common::metrics_without_timing(&out)));
    }
    assert_eq!(params[0], params[1]);
}

/// The learner forked over a pool of two and run on its calling thread alone
/// (`par::set_serial`, what a session switches to while it is faster) computes the same
/// updates bit for bit.
#[test]
fn updates_on_one_thread_equal_updates_forked_over_two() {
    use mavtrack::rng::CounterRng;
    use mavtrack::sac::{Batch, Sac};
    let c = Config::default();
    let h = mavtrack::env::SimParams::from_config(&c).actor_obs_dim();
    let mut rng = CounterRng::new(3, 99);
    let replay = mavtrack::bench::random_replay(&c, 2000, &mut rng);
    let start = Sac::new(&c.sac, h, &mut rng);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let learn = |serial: bool| {
        pool.install(|| {
            mavtrack::par::set_serial(serial);
            let (mut sac, mut rng) = (start.clone(), CounterRng::new(4, 5));
            let (mut batch, mut idx) = (Batch::default(), Vec::new());
            for _ in 0..30 {
                replay.sample(c.sac.batch_size, &mut rng, &mut idx, &mut batch);
                sac.update(&batch, &mut rng);
            }
            mavtrack::par::set_serial(false);
            (
                sac.actor.params,
                sac.actor_avg.params,
                sac.q1.target.params,
                sac.q2.net.params,
                sac.log_alpha,
                rng,
            )
        })
    };
    let (forked, alone) = (learn(false), learn(true));
    assert!(forked == alone, "one thread and two threads differ");
    assert_ne!(forked.0, start.actor.params, "the updates moved the actor");
}

#[test]
fn a_stopped_and_resumed_run_equals_an_uninterrupted_one() {
    let c = tiny_config();
    let stop = AtomicBool::new(false);
    let straight = dir("straight");
    train(&c, &opts(&straight, false, None), &stop).unwrap();
    let staged = dir("staged");
    let s1 = train(&c, &opts(&staged, false, Some(130)), &stop).unwrap();
    assert_eq!(s1.progress.updates, 130);
    // A killed session may have logged rows past its checkpoint: simulate one.
    let mut m = std::fs::read_to_string(staged.join("metrics.csv")).unwrap();
    m.push_str(&format!(
        "999999,150{}\n",
        ",0".repeat(m.lines().next().unwrap().split(',').count() - 2)
    ));
    std::fs::write(staged.join("metrics.csv"), m).unwrap();
    let s2 = train(&c, &opts(&staged, true, None), &stop).unwrap();
    assert_eq!(s2.progress.updates, 300);
    assert_eq!(
        actor_params(&straight),
        actor_params(&staged),
        "resumed run must equal the straight run"
    );
    assert_eq!(
        common::metrics_without_timing(&straight),
        common::metrics_without_timing(&staged)
    );
    // The policy file names every session that produced it: commit, start, command line.
    let prov = Policy::load(&staged.join("policy_latest.safetensors"))
        .unwrap()
        .meta
        .provenance;
    let sessions: Vec<&str> = prov["sessions"].lines().collect();
    assert_eq!(sessions.len(), 2, "{sessions:?}");
    assert!(
        sessions[0].starts_with("commit ") && sessions[0].contains("from update 0: "),
        "{}",
        sessions[0]
    );
    assert!(sessions[1].contains("from update 130: "), "{}", sessions[1]);
    assert!(!prov["commit"].is_empty());
    // `mavtrack export`: a checkpoint gives the policy the run shipped at that update.
    for (kind, file) in [
        ("latest", "policy_latest.safetensors"),
        ("best", "policy_best.safetensors"),
    ] {
        let ckpt = mavtrack::sac::checkpoint::checkpoint_dir(&staged.join("ckpt"), kind)
            .unwrap()
            .unwrap();
        let exported = mavtrack::train::export_policy(&ckpt.join("model.safetensors")).unwrap();
        let shipped = Policy::load(&staged.join(file)).unwrap();
        assert_eq!(exported.actor.params, shipped.actor.params, "{kind}");
        assert_eq!(exported.meta.obs_layout, shipped.meta.obs_layout);
        assert_eq!(
            exported.meta.provenance["updates"], shipped.meta.provenance["updates"],
            "{kind}"
        );
        assert_eq!(
            exported.meta.provenance["commit"], prov["commit"],
            "the session that trained it"
        );
    }
    let err = format!(
        "{:#}",
        mavtrack::train::export_policy(&staged.join("policy.safetensors")).unwrap_err()
    );
    assert!(
        err.contains("policy.safetensors is not a training checkpoint"),
        "{err}"
    );
    // Best checkpoint and policy exist; a fresh train into a used directory is refused.
    assert!(staged.join("policy_best.safetensors").exists());
    assert!(staged.join("ckpt/best.json").exists());
    let err = train(&c, &opts(&staged, false, None), &stop)
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
}

/// `train.members = 2`: member 0 is the single run of the seed, member 1 the run of seed +
/// 1000, the run's policy their trimmed mean; a run cut inside its first member and resumed
/// writes the same ensemble, and `run_config` reads the ensemble's own config back.
#[test]
fn an_ensemble_run_trains_its_members_and_ships_their_mean_and_resumes_exactly() {
    let mut c = tiny_config();
    c.train.budget_updates = 200;
    let stop = AtomicBool::new(false);
    let single = dir("ensemble-single");
    train(&c, &opts(&single, false, None), &stop).unwrap();
    let mut e = c.clone();
    e.train.members = 2;
    let straight = dir("ensemble-straight");
    let s = train(&e, &opts(&straight, false, None), &stop).unwrap();
    assert_eq!(s.progress.updates, 400, "the members' updates summed");
    assert_eq!(
        actor_params(&straight.join("member0")),
        actor_params(&single),
        "member 0 is the single run of the seed"
    );
    assert_ne!(
        actor_params(&straight.join("member1")),
        actor_params(&single),
        "member 1 trains with another seed"
    );
    let members: Vec<Policy> = (0..2)
        .map(|k| Policy::load(&straight.join(format!("member{k}/policy.safetensors"))).unwrap())
        .collect();
    let sim = mavtrack::env::SimParams::from_config(&c);
    let want = Policy::mean_of(&members).unwrap().trimmed(&sim).unwrap();
    let shipped = Policy::load(&straight.join("policy.safetensors")).unwrap();
    assert_eq!(shipped.actor.params, want.actor.params);
    assert_eq!(shipped.meta.action_trim, want.meta.action_trim);
    assert_eq!(shipped.meta.provenance["members"], "2");
    assert_eq!(
        shipped.meta.provenance["member1_seed"],
        (c.seed + 1000).to_string()
    );
    assert_eq!(shipped.meta.provenance["updates"], "400");
    assert!(!shipped.meta.provenance.contains_key("selected"));
    assert_eq!(
        shipped.meta.provenance["member1_selected"],
        members[1].meta.provenance["selected"]
    );
    // Cut inside member 0, then resumed: the same ensemble.
    let staged = dir("ensemble-staged");
    train(&e, &opts(&staged, false, Some(130)), &stop).unwrap();
    assert!(
        !staged.join("policy.safetensors").exists(),
        "no ensemble before every member ends"
    );
    assert!(!staged.join("member1").exists());
    assert_eq!(
        mavtrack::train::run_config(&staged).unwrap().train.members,
        2
    );
    train(&e, &opts(&staged, true, None), &stop).unwrap();
    let resumed = Policy::load(&staged.join("policy.safetensors")).unwrap();
    assert_eq!(resumed.actor.params, shipped.actor.params);
    assert_eq!(resumed.meta.action_trim, shipped.meta.action_trim);
    // A fresh run into a used ensemble directory is refused, and so is an ensemble into a
    // single run's directory.
    let err = train(&e, &opts(&staged, false, None), &stop)
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    let err = train(&e, &opts(&single, false, None), &stop)
        .unwrap_err()
        .to_string();
    assert!(err.contains("single run"), "{err}");
}

/// `sac.learning_rate_final`: the rate falls linearly over the update budget, the run differs
/// from a constant-rate one, and a stopped and resumed run equals an uninterrupted one.
#[test]
fn a_decaying_learning_rate_is_applied_and_resumes_exactly() {
    let mut c = tiny_config();
    c.sac.learning_rate_final = 0.1;
    let lr = |u| mavtrack::train::learning_rate(&c, u) as f64;
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
    assert!(close(lr(0), 3e-4) && close(lr(150), 1.65e-4) && close(lr(300), 3e-5));
    assert!(
        close(lr(600), 3e-5),
        "held at the final rate past the budget"
    );
    let straight = resumes_exactly(&c, "lr");
    let constant = dir("lr-constant");
    train(&tiny_config(), &opts(&constant, false, None), &stop_flag()).unwrap();
    assert_ne!(actor_params(&straight), actor_params(&constant));
}

/// Trains `c` straight through and stopped at 130 updates then resumed; asserts the two
/// actors are equal and returns the straight run's directory.
fn resumes_exactly(c: &Config, name: &str) -> PathBuf {
    let stop = AtomicBool::new(false);
    let straight = dir(&format!("{name}-straight"));
    train(c, &opts(&straight, false, None), &stop).unwrap();
    let staged = dir(&format!("{name}-staged"));
    train(c, &opts(&staged, false, Some(130)), &stop).unwrap();
    train(c, &opts(&staged, true, None), &stop).unwrap();
    assert_eq!(actor_params(&straight), actor_params(&staged));
    straight
}

/// `sac.critic_layer_norm`: a run with normalised critics differs from a plain one, and a
/// stopped and resumed run equals an uninterrupted one (the checkpoint's critics come back
/// normalised).
#[test]
fn layer_normalised_critics_train_differently_and_resume_exactly() {
    let mut c = tiny_config();
    c.sac.critic_layer_norm = true;
    let straight = resumes_exactly(&c, "layer-norm");
    c.sac.critic_layer_norm = false;
    let plain = dir("layer-norm-plain");
    train(&c, &opts(&plain, false, None), &stop_flag()).unwrap();
    assert_ne!(actor_params(&straight), actor_params(&plain));
}

/// `sac.n_step`: a run with three-step returns differs from a one-step one, and a stopped
/// and resumed run equals an uninterrupted one (the returns are rebuilt from the replay).
#[test]
fn n_step_returns_train_differently_and_resume_exactly() {
    let mut c = tiny_config();
    c.sac.n_step = 3;
    let straight = resumes_exactly(&c, "nstep");
    let one = dir("nstep-one");
    train(&tiny_config(), &opts(&one, false, None), &stop_flag()).unwrap();
    assert_ne!(actor_params(&straight), actor_params(&one));
}

#[test]
fn policy_file_round_trips_and_checks_the_contract() {
    let c = tiny_config();
    let out = dir("policy");
    train(&c, &opts(&out, false, None), &stop_flag()).unwrap();
    let mut p = Policy::load(&out.join("policy.safetensors")).unwrap();
    let sim = mavtrack::env::SimParams::from_config(&c);
    p.check_compatible(&sim).unwrap();
    let obs = vec![0.1f32; 2 * sim.actor_obs_dim()];
    let mut a1 = vec![0.0; 8];
    p.act(&obs, &mut a1);
    let s = c.sac.action_scale;
    assert_eq!(
        p.meta.action_scale,
        s.map(|x| x as f32),
        "the action scale travels in the policy file"
    );
    assert!(a1
        .iter()
        .zip(s.iter().cycle())
        .all(|(a, s)| a.abs() <= *s as f32));
    assert_eq!(&a1[..4], &a1[4..], "deterministic and row-independent");
    let mut other = c.clone();
    other.task.history_len = 10;
    let err = p
        .check_compatible(&mavtrack::env::SimParams::from_config(&other))
        .unwrap_err()
        .to_string();
    assert!(err.contains("history_len"), "{err}");
    let mut other = c.clone();
    other.dynamics.max_body_rate = 3.0;
    let err = p
        .check_compatible(&mavtrack::env::SimParams::from_config(&other))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("dynamics.max_body_rate = 4 rad/s but the config has 3 rad/s"),
        "{err}"
    );
    let mut other = c.clone();
    other.task.observe_command = false;
    let err = p
        .check_compatible(&mavtrack::env::SimParams::from_config(&other))
        .unwrap_err()
        .to_string();
    assert!(err.contains("task.observe_command = true"), "{err}");
    // The thrust-rate mapping is part of the contract, and the evaluation gives a policy its own.
    use mavtrack::config::ThrustRateMapping;
    use mavtrack::sac::policy::{ACTION_LAYOUT, ACTION_LAYOUT_RELATIVE_ABOVE_HOVER};
    let trained = mavtrack::env::SimParams::from_config(&c).thrust_rate_mapping;
    assert_eq!(p.thrust_rate_mapping(), Some(trained));
    let mappings = [
        (ThrustRateMapping::Absolute, ACTION_LAYOUT, "\"absolute\""),
        (
            ThrustRateMapping::RelativeAboveHover,
            ACTION_LAYOUT_RELATIVE_ABOVE_HOVER,
            "\"relative_above_hover\"",
        ),
    ];
    for (mapping, layout, name) in mappings {
        let mut other = c.clone();
        other.task.thrust_rate_mapping = mapping;
        let sim = mavtrack::env::SimParams::from_config(&other);
        // A policy made for that mapping records its layout and gets its mapping back from any config.
        let made = Policy::new(
            p.actor.clone(),
            &sim,
            p.meta.action_scale,
            Default::default(),
        );
        assert_eq!(made.meta.action_layout, layout);
        assert_eq!(made.thrust_rate_mapping(), Some(sim.thrust_rate_mapping));
        assert_eq!(
            made.fitted_sim(&c).unwrap().thrust_rate_mapping,
            sim.thrust_rate_mapping
        );
        assert_eq!(p.fitted_sim(&other).unwrap().thrust_rate_mapping, trained);
        if sim.thrust_rate_mapping != trained {
            let err = p.check_compatible(&sim).unwrap_err().to_string();
            assert!(
                err.contains("task.thrust_rate_mapping") && err.contains(name),
                "{err}"
            );
        }
    }
    let mut unknown = p.clone();
    unknown.meta.action_layout = "tanh-normalised-[wx,wy,wz,lambda*g(f)]/v9".into();
    let err = unknown
        .check_compatible(&mavtrack::env::SimParams::from_config(&c))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("action_layout") && err.contains(ACTION_LAYOUT_RELATIVE_ABOVE_HOVER),
        "{err}"
    );
    assert!(Policy::load(&out.join("metrics.csv")).is_err());
}

/// A policy trained with the command state observed (by the critics too) says so in its
/// file, reads 3 H + 3 + 6 + 5 values (the attitude, the filter's estimates, the command
/// state), and the evaluation gives it that observation whatever the evaluation config's
/// `task.observe_command` (the observation belongs to the controller, not the plant).
#[test]
fn a_policy_is_evaluated_with_the_observation_it_was_trained_with() {
    use mavtrack::eval::{cell_config, run_cell, Controller};
    use mavtrack::sac::policy::{OBS_LAYOUT, OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT};
    let c = tiny_config();
    assert!(c.task.observe_command, "the default");
    assert!(
        c.sac.critic_observes_command,
        "the default: the critics read it too, and the update runs with it"
    );
    let out = dir("policy_command");
    train(&c, &opts(&out, false, None), &stop_flag()).unwrap();
    let with = Policy::load(&out.join("policy.safetensors")).unwrap();
    assert_eq!(
        with.meta.obs_layout, OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT,
        "the default: the attitude, the filter's estimates, the thrust washed out"
    );
    assert_eq!(with.meta.actor_sizes[0], 45 + 3 + 6 + 5);
    assert!(with.observes_command());
    let plain_out = dir("policy_plain");
    let mut paper_layout = tiny_config();
    paper_layout.task.observe_command = false;
    paper_layout.task.observe_attitude = false;
    paper_layout.task.observe_filter = false;
    paper_layout.sac.critic_observes_command = false;
    train(&paper_layout, &opts(&plain_out, false, None), &stop_flag()).unwrap();
    let plain = Policy::load(&plain_out.join("policy.safetensors")).unwrap();
    assert_eq!(plain.meta.obs_layout, OBS_LAYOUT);
    let mut e = Config::default();
    e.eval.duration = 2.0;
    for observe in [false, true] {
        e.task.observe_command = observe;
        for p in [&with, &plain] {
            let (r, _) = run_cell(
                &cell_config(&e, 1.0, 0.0),
                &Controller::Policy(Box::new(p.clone())),
                2,
                None,
            )
            .unwrap();
            assert_eq!(
                r.steps,
                2 * 40,
                "{}: both runs go the whole 2 s",
                p.meta.obs_layout
            );
        }
    }
}

/// A policy trained with the attitude and the filter's estimates observed says so in its file
/// and reads 3 H + 3 + 6 + 5 values; its critics read them too; its equilibrium observation
/// is level and still (the estimates zero); its contract names the nine values; an
/// environment without the attitude or the filter is refused by the key's name, and the
/// evaluation gives the policy its own sensors.
#[test]
fn a_policy_trained_with_the_attitude_and_filter_observed_carries_them() {
    use mavtrack::eval::{cell_config, run_cell, Controller};
    use mavtrack::sac::policy::OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT;
    let c = tiny_config();
    assert!(
        c.task.observe_attitude && c.task.observe_filter,
        "the default"
    );
    let out = dir("policy_attitude");
    train(&c, &opts(&out, false, None), &stop_flag()).unwrap();
    let p = Policy::load(&out.join("policy.safetensors")).unwrap();
    assert_eq!(
        p.meta.obs_layout,
        OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT
    );
    assert_eq!(p.meta.actor_sizes[0], 45 + 3 + 6 + 5);
    assert!(p.observes_attitude() && p.observes_filter() && p.observes_command());
    use mavtrack::sac::checkpoint::{checkpoint_dir, LoadedTensors};
    let latest = checkpoint_dir(&out.join("ckpt"), "latest")
        .unwrap()
        .unwrap();
    let ckpt = LoadedTensors::read(&latest.join("model.safetensors")).unwrap();
    let critic_in = 9 + 3 + 6 + 5 + 4; // o_c, the attitude, the estimates, the command state, u
    let w = ckpt.f32("q1.l0.weight", &[critic_in, c.sac.critic_hidden[0]]);
    assert!(w.is_ok(), "{w:?}");
    let sim = p.fitted_sim(&c).unwrap();
    let eq = p.equilibrium_observation(&sim, 9.8);
    assert_eq!(&eq[45..48], &[0.0, 0.0, 1.0], "level flight");
    assert_eq!(&eq[48..54], &[0.0; 6], "at rest relative to the target");
    assert_eq!(&eq[..45], &[0.0; 45]);
    let contract = mavtrack::export::contract::observation(&p);
    let names: Vec<&str> = contract.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names.len(), 59);
    assert_eq!(&names[45..49], &["up_x", "up_y", "up_z", "v_rel_x"]);
    assert_eq!(names[54], "thrust");
    assert!(
        contract[54].meaning.contains("low-pass"),
        "the washed-out thrust: {}",
        contract[54].meaning
    );
    let mut without = sim;
    without.observe_attitude = 0;
    let err = p.check_compatible(&without).unwrap_err().to_string();
    assert!(err.contains("task.observe_attitude = true"), "{err}");
    let mut without = sim;
    without.observe_filter = 0;
    let err = p.check_compatible(&without).unwrap_err().to_string();
    assert!(err.contains("task.observe_filter = true"), "{err}");
    let mut e = Config::default();
    e.eval.duration = 2.0;
    // An evaluation config without them.
    (e.task.observe_attitude, e.task.observe_filter) = (false, false);
    let (r, _) = run_cell(
        &cell_config(&e, 1.0, 0.0),
        &Controller::Policy(Box::new(p.clone())),
        2,
        None,
    )
    .unwrap();
    assert_eq!(r.steps, 2 * 40, "both runs go the whole 2 s");
}

/// `p` written to a fresh directory `name` and read back.
fn saved_and_loaded(p: &Policy, name: &str) -> Policy {
    let out = dir(name);
    std::fs::create_dir_all(&out).unwrap();
    p.save(&out.join("p.safetensors")).unwrap();
    Policy::load(&out.join("p.safetensors")).unwrap()
}

/// An untrained actor with `inputs` inputs, 16 and 8 (the head) units, deterministic weights.
fn random_actor(inputs: usize) -> mavtrack::nn::Mlp {
    let mut x = 0.37f32;
    let mut uniform = || {
        x = (x * 9301.0 + 0.49297).fract();
        x
    };
    mavtrack::nn::Mlp::new(&[inputs, 16, 8], &mut uniform)
}

/// `Policy::trimmed` subtracts the untrimmed action at the equilibrium observation from every
/// action: the trimmed policy outputs zero there at every hover thrust, elsewhere exactly the
/// untrimmed action less the trim; the trim travels in the file. A policy that observes the
/// absolute thrust is refused (its equilibrium differs with the mass).
#[test]
fn a_trimmed_policy_is_zero_at_equilibrium_and_otherwise_unchanged() {
    use mavtrack::env::SimParams;
    let c = Config::default(); // the thrust washed out
    let sim = SimParams::from_config(&c);
    let mut p = Policy::new(
        random_actor(sim.actor_obs_dim()),
        &sim,
        [0.25, 0.25, 0.25, 1.0],
        Default::default(),
    );
    let mut t = p.trimmed(&sim).unwrap();
    let trim = t.meta.action_trim;
    let mut at_eq = [0.0f32; 4];
    p.act(&p.equilibrium_observation(&sim, 9.8), &mut at_eq);
    assert_eq!(trim, at_eq);
    assert!(
        trim.iter().all(|&x| x != 0.0),
        "an untrained actor is not zero at equilibrium: {trim:?}"
    );
    for f in [5.88, 9.8, 13.72] {
        let u = t.equilibrium_action(&sim, f);
        assert!(u.iter().all(|x| x.abs() < 1e-6), "thrust {f}: {u:?}");
    }
    let obs: Vec<f32> = (0..2 * sim.actor_obs_dim())
        .map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.02)
        .collect();
    let (mut a, mut b) = ([0.0f32; 8], [0.0f32; 8]);
    p.act(&obs, &mut a);
    t.act(&obs, &mut b);
    for j in 0..8 {
        assert!(
            (b[j] - (a[j] - trim[j % 4])).abs() < 1e-7,
            "action {j}: {} vs {} - {}",
            b[j],
            a[j],
            trim[j % 4]
        );
    }
    assert_eq!(saved_and_loaded(&t, "trim").meta.action_trim, trim);
    assert_eq!(p.meta.action_trim, [0.0; 4], "trimming makes a copy");
    // The paper's layout can be trimmed; the absolute thrust cannot.
    let mut paper = Config::default();
    paper.task.observe_command = false;
    let ps = SimParams::from_config(&paper);
    assert!(Policy::new(
        random_actor(ps.actor_obs_dim()),
        &ps,
        [1.0; 4],
        Default::default()
    )
    .trimmed(&ps)
    .is_ok());
    let mut absolute = c.clone();
    absolute.task.thrust_washout = 0.0;
    let cs = SimParams::from_config(&absolute);
    let err = Policy::new(
        random_actor(cs.actor_obs_dim()),
        &cs,
        [1.0; 4],
        Default::default(),
    )
    .trimmed(&cs)
    .unwrap_err()
    .to_string();
    assert!(err.contains("task.thrust_washout > 0"), "{err}");
}

/// A policy trained with a thrust washout carries the filter's gain in its file, is refused by an
/// environment with another (or none) naming `task.thrust_washout`, and is evaluated with its own
/// filter whatever the evaluation config says; older files read as no washout.
#[test]
fn a_thrust_washout_travels_with_the_policy_and_is_checked() {
    use mavtrack::env::SimParams;
    use mavtrack::eval::{cell_config, run_cell, Controller};
    use mavtrack::sac::policy::{
        OBS_LAYOUT_ATTITUDE_FILTER_COMMAND, OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT,
    };
    let mut c = Config::default();
    assert_eq!(c.task.thrust_washout, 0.5, "the default");
    // The equilibrium commands below are compared in N/s at two thrusts: the mapping that
    // does not scale them by the thrust.
    c.task.thrust_rate_mapping = mavtrack::config::ThrustRateMapping::Absolute;
    let sim = SimParams::from_config(&c);
    let actor = random_actor(sim.actor_obs_dim());
    let p = Policy::new(
        actor.clone(),
        &sim,
        [0.25, 0.25, 0.25, 1.0],
        Default::default(),
    );
    let loaded = saved_and_loaded(&p, "washout");
    assert_eq!(
        loaded.meta.obs_layout,
        OBS_LAYOUT_ATTITUDE_FILTER_COMMAND_WASHOUT
    );
    assert_eq!(loaded.meta.thrust_washout_gain, sim.thrust_washout_gain);
    assert!(loaded.observes_command() && sim.thrust_washout_gain > 0.0);
    loaded.check_compatible(&sim).unwrap();
    for tau in [0.0, 2.0] {
        let mut other = c.clone();
        other.task.thrust_washout = tau;
        let err = loaded
            .check_compatible(&SimParams::from_config(&other))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!(
                "task.thrust_washout = 0.5000 s but the environment has {tau:.4} s"
            )),
            "{err}"
        );
    }
    // The same actor without the washout has the plain command layout and refuses a washout.
    let mut absolute = Config::default();
    absolute.task.thrust_washout = 0.0;
    let plain_sim = SimParams::from_config(&absolute);
    let plain = Policy::new(
        actor,
        &plain_sim,
        [0.25, 0.25, 0.25, 1.0],
        Default::default(),
    );
    assert_eq!(
        (
            plain.meta.obs_layout.as_str(),
            plain.meta.thrust_washout_gain
        ),
        (OBS_LAYOUT_ATTITUDE_FILTER_COMMAND, 0.0)
    );
    assert!(plain
        .check_compatible(&sim)
        .unwrap_err()
        .to_string()
        .contains("task.thrust_washout = 0.0000 s"));
    // In equilibrium the filter has settled: the washed-out policy sees the same at every
    // hover thrust, through its own sensors even when handed a config without the washout.
    let mut q = loaded.clone();
    assert_eq!(
        q.equilibrium_action(&plain_sim, 5.88),
        q.equilibrium_action(&plain_sim, 13.72)
    );
    let mut q = plain.clone();
    assert_ne!(
        q.equilibrium_action(&sim, 5.88),
        q.equilibrium_action(&sim, 13.72)
    );
    // The evaluation gives each policy its own filter: both run under either config.
    let mut e = Config::default();
    e.eval.duration = 1.0;
    for tau in [0.0, 3.0] {
        e.task.thrust_washout = tau;
        for q in [&loaded, &plain] {
            let (r, _) = run_cell(
                &cell_config(&e, 1.0, 0.0),
                &Controller::Policy(Box::new(q.clone())),
                2,
                None,
            )
            .unwrap();
            assert_eq!(
                r.steps,
                2 * 20,
                "{}: both runs go the whole 1 s",
                q.meta.obs_layout
            );
        }
    }
}

/// A replay buffer of `n` transitions with N(0, 1) observations (45 actor, 9 critic values),
/// actions sampled from `sac` and reward `reward(action)`; returns it and the last observation
/// row (48 values: the actor's next observation is its 3 to 48).
fn random_replay(
    sac: &mut mavtrack::sac::Sac,
    rng: &mut mavtrack::rng::CounterRng,
    n: usize,
    reward: impl Fn(&[f32]) -> f32,
    terminated: bool,
) -> (mavtrack::sac::ReplayBuffer, Vec<f32>) {
    let mut rb = mavtrack::sac::ReplayBuffer::new(n, 45, 0, 9);
    let (mut obs, mut a) = (vec![0.0f32; 48], vec![0.0f32; 4]);
    for _ in 0..n {
        rng.fill_normal(&mut obs);
        sac.sample_actions(&obs[..45], rng, &mut a);
        rb.push(
            &obs[..45],
            &obs[..9],
            &a,
            reward(&a),
            terminated,
            false,
            &obs[3..48],
            &obs[..9],
        );
    }
    (rb, obs)
}

fn stop_flag() -> AtomicBool {
    AtomicBool::new(false)
}

/// Train `c` in a fresh directory `name`, then evaluate its policy and the hovering policy
/// (zero action) on `episodes` episodes of `seed`.
fn train_then_evaluate(
    c: &Config,
    name: &str,
    episodes: usize,
    seed: u32,
) -> (mavtrack::train::EvalResult, mavtrack::train::EvalResult) {
    let out = dir(name);
    train(c, &opts(&out, false, None), &stop_flag()).unwrap();
    let mut p = Policy::load(&out.join("policy.safetensors")).unwrap();
    let trained = evaluate(c, episodes, seed, |o, a| p.act(o, a)).unwrap();
    let hover = evaluate(c, episodes, seed, |_, a| a.fill(0.0)).unwrap();
    (trained, hover)
}

/// The easy setting: hold a fixed target at the set point (alpha 1, no delay, no noise, spawn
/// noise 0.3 m, action scale 1/4: 1 rad/s and 5 N/s, the target lost at 10 m), 64-wide
/// networks with plain critics, CAPS weights 5 and 1, 30 k updates of batch 128. Environments and updates on the
/// CPU.
fn easy_setting() -> Config {
    let mut c = Config {
        backend: mavtrack::config::Backend::Cpu,
        ..Config::default()
    }; // tests never depend on a GPU
    c.domain.alpha = [1.0, 1.0];
    c.domain.delay = [0.0, 0.0];
    c.train.members = 1; // the learner alone
    c.sac.action_scale = [0.25; 4];
    c.task.noise_std = 0.0;
    c.task.observe_filter = false; // no measurement noise to filter
    c.task.spawn_std = 0.3;
    c.task.far_spawn_fraction = 0.0;
    c.task.episode_duration = 5.0;
    c.target.weights.fixed = 1.0;
    c.target.weights.sinusoid = 0.0;
    c.target.stop_probability = 0.0;
    c.sac.actor_hidden = vec![64, 64];
    c.sac.critic_hidden = vec![64, 64];
    c.sac.batch_size = 128;
    c.sac.buffer_size = 100_000;
    c.sac.gamma = 0.95;
    c.sac.initial_temperature = 0.1;
    c.sac.actor_average_tau = 0.001; // a 1000-update deployed average for a 30 k-update run
    (c.sac.smooth_temporal, c.sac.smooth_spatial) = (5.0, 1.0); // its own, whatever the default's
    c.sac.critic_layer_norm = false; // its own plain critics, whatever the default's
    c.task.lost_distance = 10.0;
    c.train.num_envs = 8;
    c.train.updates_per_step = 4;
    c.train.warmup_steps = 500;
    c.train.budget_minutes = 0.0;
    c.train.budget_updates = 30_000;
    c.train.eval_every_updates = 0;
    c.train.checkpoint_every_updates = 0;
    c.train.log_every_updates = 2000;
    c
}

/// Train `c` (the easy setting) and assert its policy is far below what hovering in place
/// (0.50 m) or random actions (2.9 m) reach on 32 episodes.
fn learns_the_easy_setting(c: &Config, name: &str) {
    let (trained, hover) = train_then_evaluate(c, name, 32, 77);
    let mut rng = mavtrack::rng::CounterRng::new(0, 9);
    let random = evaluate(c, 32, 77, |_, a| {
        rng.fill_uniform(a);
        a.iter_mut().for_each(|x| *x = 2.0 * *x - 1.0)
    })
    .unwrap();
    eprintln!(
        "{name}: mean |e|: trained {:.3} m, hover {:.3} m, random {:.3} m",
        trained.mean_err, hover.mean_err, random.mean_err
    );
    assert!(
        trained.mean_err < 0.4,
        "trained policy error {} m",
        trained.mean_err
    );
    assert!(hover.mean_err > 0.45 && random.mean_err > 0.45);
}

/// SAC learns the easy setting on the CPU. About 20 s of training.
#[test]
fn sac_learns_the_easy_setting() {
    learns_the_easy_setting(&easy_setting(), "learn");
}

/// The same with the whole iteration resident on the wgpu adapter (environments, acting,
/// replay ring, updates: `backend = "wgpu"`, `train.learner = "device"`). Ignored: about half
/// an hour on lavapipe (2 cores); `cargo test --release --test integration train:: -- --ignored`.
#[test]
#[ignore]
fn the_resident_device_loop_learns_the_easy_setting() {
    if common::gpu_context("the resident loop's training").is_none() {
        return;
    }
    let mut c = easy_setting();
    c.backend = mavtrack::config::Backend::Wgpu;
    c.train.learner = mavtrack::config::Learner::Device;
    learns_the_easy_setting(&c, "learn-device");
}

/// The default recipe itself (`Config::default`, one member, its budget cut to 40 k updates, about a
/// minute, no checkpoints, and the latest policy kept: at this budget the run's own choice
/// would rank policies that all still diverge): its policy's error on the run's evaluation
/// episodes is under half of what hovering in place reaches there (measured: 2.24 m against
/// 7.17, episodes that lose the target only beyond 20 m; the deployed actor, averaged over
/// 10 000 updates, still carries the first updates' policies). An untrained or broken learner
/// stays at the hover level or above.
#[test]
fn the_default_recipe_learns_in_a_short_budget() {
    let mut c = Config {
        backend: mavtrack::config::Backend::Cpu,
        ..Config::default()
    };
    c.train.budget_updates = 40_000;
    c.train.checkpoint_every_updates = 0;
    c.train.eval_every_updates = 0;
    c.train.select_every_updates = 0;
    c.train.members = 1; // one member: the ensemble's mean is checked in its own test
    let (n, seed) = (c.train.eval_episodes, c.train.eval_seed);
    let (trained, hover) = train_then_evaluate(&c, "default-short", n, seed);
    eprintln!(
        "default recipe, 40 k updates: mean |e| {:.3} m (hovering: {:.3} m)",
        trained.mean_err, hover.mean_err
    );
    assert!(
        trained.mean_err < 0.5 * hover.mean_err,
        "trained {} m, hover {} m",
        trained.mean_err,
        hover.mean_err
    );
}

/// The update itself, on a one-step problem: the deterministic action converges to the
/// reward's maximiser (no bootstrap: every transition terminates).
#[test]
fn sac_solves_a_bandit() {
    use mavtrack::sac::{Batch, ReplayBuffer, Sac};
    let mut c = Config {
        backend: mavtrack::config::Backend::Cpu,
        ..Config::default()
    }; // tests never depend on a GPU
    c.sac.actor_hidden = vec![64, 64];
    c.sac.critic_hidden = vec![64, 64];
    let mut rng = mavtrack::rng::CounterRng::new(0, 0);
    c.sac.actor_average_tau = 1.0; // deploy the live actor: this checks the update itself
    let mut sac = Sac::new(&c.sac, 45, &mut rng);
    let mut rb = ReplayBuffer::new(10_000, 45, 0, 9);
    let target = [0.5f32, -0.3, 0.1, 0.7];
    let (mut obs, mut a) = (vec![0.0f32; 48], vec![0.0f32; 4]);
    let (mut b, mut idx) = (Batch::default(), Vec::new());
    for it in 0..5000 {
        rng.fill_normal(&mut obs);
        sac.sample_actions(&obs[..45], &mut rng, &mut a);
        let r = -a
            .iter()
            .zip(&target)
            .map(|(x, t)| (x - t) * (x - t))
            .sum::<f32>();
        rb.push(
            &obs[..45],
            &obs[..9],
            &a,
            r,
            true,
            false,
            &obs[3..48],
            &obs[..9],
        );
        if it >= 256 {
            rb.sample(256, &mut rng, &mut idx, &mut b);
            sac.update(&b, &mut rng);
        }
    }
    let mut m = vec![0.0; 4];
    sac.mean_actions(&obs[..45], &mut m);
    for (x, t) in m.iter().zip(&target) {
        assert!(
            (x - t).abs() < 0.1,
            "mean action {m:?} vs optimum {target:?}"
        );
    }
}

/// The deployed actor is the Polyak average of the live one: after each update
/// pi_bar <- (1 - tau) pi_bar + tau pi, and mean actions come from pi_bar.
#[test]
fn deployed_actor_is_the_polyak_average_of_the_live_actor() {
    use mavtrack::sac::{Batch, Sac};
    let mut c = Config::default();
    c.sac.actor_hidden = vec![16];
    c.sac.critic_hidden = vec![16];
    c.sac.actor_average_tau = 0.25;
    let mut rng = mavtrack::rng::CounterRng::new(4, 0);
    let mut sac = Sac::new(&c.sac, 45, &mut rng);
    let (rb, obs) = random_replay(&mut sac, &mut rng, 64, |_| 1.0, false);
    let (mut b, mut idx) = (Batch::default(), Vec::new());
    let mut expected = sac.actor_avg.params.clone();
    for _ in 0..3 {
        rb.sample(32, &mut rng, &mut idx, &mut b);
        sac.update(&b, &mut rng);
        expected
            .iter_mut()
            .zip(&sac.actor.params)
            .for_each(|(e, p)| *e += 0.25 * (p - *e));
    }
    assert_ne!(sac.actor.params, sac.actor_avg.params);
    let worst = expected
        .iter()
        .zip(&sac.actor_avg.params)
        .map(|(e, p)| (e - p).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "averaged actor off by {worst}");
    let (mut m_avg, mut m_live) = (vec![0.0; 4], vec![0.0; 4]);
    sac.mean_actions(&obs[..45], &mut m_avg);
    let avg = std::mem::replace(&mut sac.actor_avg, sac.actor.clone());
    sac.mean_actions(&obs[..45], &mut m_live);
    sac.actor_avg = avg;
    assert_ne!(m_avg, m_live, "mean actions come from the averaged actor");
}

/// `train --resume DIR` continues the run as it was configured (its own budgets and backend,
/// not configs/default.toml's); a different --config, --seed or an edited DIR/config.toml is
/// refused naming the keys; only the budget flags change it.
#[test]
fn a_resumed_run_keeps_its_config_and_refuses_changes_by_key() {
    let root = dir("resume-config");
    std::fs::create_dir_all(&root).unwrap();
    let c = tiny_config();
    let cfg = root.join("tiny.toml");
    std::fs::write(&cfg, toml::to_string(&c).unwrap()).unwrap();
    let run = root.join("run");
    let train = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_mavtrack"))
            .arg("train")
            .arg("--quiet")
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let (r, d, cf) = (run.to_str().unwrap(), "--resume", cfg.to_str().unwrap());
    let (code, text) = train(&["--config", cf, "--out", r]);
    assert_eq!(code, Some(0), "{text}");
    // No --config: the run's own budget (300 updates, not the default recipe's 60 minutes)
    // and backend.
    let (code, text) = train(&[d, r]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains(" 300 updates"), "{text}");
    let saved = mavtrack::config::Config::load(&run.join("config.toml")).unwrap();
    assert_eq!(
        (saved.backend, saved.train.budget_minutes),
        (mavtrack::config::Backend::Cpu, 0.0)
    );
    // The same config is fine; another one, another seed, or an edited record is refused.
    assert_eq!(train(&[d, r, "--config", cf]).0, Some(0));
    let mut wider = c.clone();
    wider.sac.actor_hidden = vec![64, 64];
    wider.task.history_len = 10;
    let cfg2 = root.join("wider.toml");
    std::fs::write(&cfg2, toml::to_string(&wider).unwrap()).unwrap();
    let (code, text) = train(&[d, r, "--config", cfg2.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("task.history_len = 15 in the run, 10 in")
            && text.contains("sac.actor_hidden = [32, 32] in the run, [64, 64] in"),
        "{text}"
    );
    assert!(text.contains("wider.toml"), "{text}");
    let (code, text) = train(&[d, r, "--seed", "5"]);
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("seed = 0 in the run, 5 in"), "{text}");
    let record = std::fs::read_to_string(run.join("config.toml")).unwrap();
    std::fs::write(
        run.join("config.toml"),
        record.replace("gamma = 0.99", "gamma = 0.95"),
    )
    .unwrap();
    let (code, text) = train(&[d, r]);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("sac.gamma = 0.99 in the run, 0.95 in") && text.contains("config.toml"),
        "{text}"
    );
    std::fs::write(run.join("config.toml"), &record).unwrap();
    // A budget flag extends it, and the record follows.
    let (code, text) = train(&[d, r, "--budget-updates", "400"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains(" 400 updates"), "{text}");
    assert_eq!(
        mavtrack::config::Config::load(&run.join("config.toml"))
            .unwrap()
            .train
            .budget_updates,
        400
    );
}

/// Checkpoints and policy files carry a format version; a file of another version is refused
/// with a message that names it, instead of being read as if it were this one.
#[test]
fn a_checkpoint_of_another_format_version_is_refused_by_name() {
    let c = tiny_config();
    let out = dir("format-version");
    train(&c, &opts(&out, false, None), &stop_flag()).unwrap();
    let ckpt = mavtrack::sac::checkpoint::checkpoint_dir(&out.join("ckpt"), "latest")
        .unwrap()
        .unwrap();
    let model = ckpt.join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    assert_eq!(
        header["__metadata__"]["checkpoint_format"],
        mavtrack::train::CHECKPOINT_FORMAT_VERSION.to_string()
    );
    header["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("checkpoint_format");
    let h = serde_json::to_vec(&header).unwrap();
    std::fs::write(
        &model,
        [&(h.len() as u64).to_le_bytes()[..], &h, &bytes[8 + n..]].concat(),
    )
    .unwrap();
    let err = format!(
        "{:#}",
        train(&c, &opts(&out, true, None), &stop_flag()).unwrap_err()
    );
    assert!(
        err.contains("checkpoint format version none")
            && err.contains(&format!(
                "reads version {}",
                mavtrack::train::CHECKPOINT_FORMAT_VERSION
            )),
        "{err}"
    );
}

/// The run's `policy.safetensors` is the policy its selection cells chose among those measured
/// (`metrics.csv`'s selection columns) by `train.select_rule`, the earlier on a tie; measured
/// again it scores the same. Without selection cells
/// it is the latest policy; a selection seed equal to the test grid's is refused.
#[test]
fn the_run_ships_the_policy_its_selection_cells_chose() {
    use mavtrack::config::SelectRule;
    let mut c = tiny_config();
    let mut out = PathBuf::new();
    for rule in [
        SelectRule::FewestDivergences,
        SelectRule::Mean,
        SelectRule::Median,
    ] {
        c.train.select_rule = rule;
        out = dir(&format!("select-{rule:?}"));
        train(&c, &opts(&out, false, None), &stop_flag()).unwrap();
        let mut rdr = csv::Reader::from_path(out.join("metrics.csv")).unwrap();
        let rows: Vec<MetricsRow> = rdr.deserialize().map(|r| r.unwrap()).collect();
        let measured: Vec<(u64, f64, f64, f64)> = rows
            .iter()
            .filter(|r| r.select_cm.is_finite())
            .map(|r| (r.updates, r.select_diverged, r.select_cm, r.select_mean_cm))
            .collect();
        assert_eq!(
            measured.iter().map(|m| m.0).collect::<Vec<_>>(),
            [100, 200, 300]
        );
        // The rule over the measured rows, the earlier on a tie.
        let key = |m: (u64, f64, f64, f64)| match rule {
            SelectRule::Median => (0.0, m.2),
            SelectRule::Mean => (0.0, m.3),
            SelectRule::FewestDivergences => (m.1, m.2),
        };
        let best = measured
            .iter()
            .copied()
            .reduce(|b, m| if key(m) < key(b) { m } else { b })
            .unwrap();
        let p = Policy::load(&out.join("policy.safetensors")).unwrap();
        assert_eq!(p.meta.provenance["updates"], best.0.to_string(), "{rule:?}");
        assert!(
            p.meta.provenance["selected"].contains(&format!("at update {}:", best.0)),
            "{}",
            p.meta.provenance["selected"]
        );
        let again = mavtrack::train::select::select_score(&c, &p, best.0).unwrap();
        assert_eq!(
            (again.diverged as f64, again.geo_median_cm),
            (best.1, best.2)
        );
    }
    let latest = Policy::load(&out.join("policy_latest.safetensors")).unwrap();
    assert_eq!(latest.meta.provenance["updates"], "300");

    let mut off = c.clone();
    off.train.select_every_updates = 0;
    let out_off = dir("select-off");
    train(&off, &opts(&out_off, false, None), &stop_flag()).unwrap();
    assert_eq!(
        actor_params(&out_off),
        Policy::load(&out_off.join("policy_latest.safetensors"))
            .unwrap()
            .actor
            .params
    );

    let mut test_seed = c.clone();
    test_seed.train.select_seed = test_seed.eval.seed;
    let err = train(
        &test_seed,
        &opts(&dir("select-seed"), false, None),
        &stop_flag(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("train.select_seed") && err.contains("eval.seed"),
        "{err}"
    );
}

/// The fast-target selection cells are flown with the stress suite's target speeds, and the
/// score is the geometric mean over both grids' cells of the median-run errors.
#[test]
fn fast_target_selection_cells_fly_the_stress_suites_targets() {
    use mavtrack::eval::suite::{FAST_PERIOD_FACTOR, FAST_RAMP_SPEED};
    use mavtrack::eval::{run_grid, Controller};
    let mut c = Config::default();
    c.eval.duration = 6.0;
    c.train.select_alphas = vec![1.0];
    c.train.select_delays = vec![0.0];
    c.train.select_runs = 4;
    c.train.select_fast_alphas = vec![0.6, 1.4];
    c.train.select_fast_delays = vec![0.05];
    c.validate().unwrap();
    let sim = mavtrack::env::SimParams::from_config(&c);
    let mut rng = mavtrack::rng::CounterRng::new(3, 1);
    let actor = mavtrack::nn::Mlp::new(&[sim.actor_obs_dim(), 16, 8], &mut || rng.uniform());
    let p = Policy::new(actor, &sim, [0.25, 0.25, 0.25, 1.0], Default::default());
    let got = mavtrack::train::select::select_score(&c, &p, 0).unwrap();
    let grid = |alphas: &[f64], delays: &[f64], fast: bool| {
        let mut g = c.clone();
        (g.eval.seed, g.eval.runs) = (c.train.select_seed, 4);
        (g.eval.alphas, g.eval.delays) = (alphas.to_vec(), delays.to_vec());
        if fast {
            (g.eval.period_factor, g.eval.ramp_speed) = (FAST_PERIOD_FACTOR, FAST_RAMP_SPEED);
        }
        run_grid(&g, &[Controller::Policy(Box::new(p.clone()))], false).unwrap()
    };
    let mut cells = grid(&[1.0], &[0.0], false);
    cells.extend(grid(&[0.6, 1.4], &[0.05], true));
    let geo = (cells
        .iter()
        .map(|r| r.median_run_cm.max(1e-3).ln())
        .sum::<f64>()
        / 3.0)
        .exp();
    assert!(
        (got.geo_median_cm - geo).abs() < 1e-9 * geo,
        "{got:?} vs {geo}"
    );
    let slow = grid(&[0.6, 1.4], &[0.05], false);
    assert_ne!(
        slow[0].median_run_cm, cells[1].median_run_cm,
        "the fast targets differ"
    );
}

/// `train.learner = "device"` (the updates on the wgpu adapter, lavapipe in CI): a run stopped
/// and resumed equals an uninterrupted one bit for bit (evaluations, selection and checkpoints
/// on the way read the device's state), and its policy stays within 1e-3 of the CPU learner's
/// run of the same seed. What separates them is the f32 rounding of the device's products and
/// transcendentals, carried through acting and the updates; how far it grows depends on the
/// training distribution (measured after 150 updates with plain critics: 5e-8 on Table I's
/// vertical amplitudes, 3.4e-5 on the default's 1-4 m, with the same episodes, collisions and
/// losses in both; 8.7e-6 with the default's normalised critics and attitude).
/// 150 Adam steps at 3e-4 move a weight by up to 4.5e-2: a learner wrong anywhere lands far
/// outside the bound.
#[test]
fn a_device_learner_run_resumes_exactly_and_follows_the_cpu_learner() {
    if common::gpu_context("the device learner's training").is_none() {
        return;
    }
    let mut c = tiny_config();
    c.train.budget_updates = 150;
    let stop = AtomicBool::new(false);
    let cpu = dir("learner-cpu");
    train(&c, &opts(&cpu, false, None), &stop).unwrap();
    c.train.learner = mavtrack::config::Learner::Device;
    let straight = dir("learner-device");
    let s = train(&c, &opts(&straight, false, None), &stop).unwrap();
    assert_eq!(s.progress.updates, 150);
    let staged = dir("learner-device-staged");
    train(&c, &opts(&staged, false, Some(60)), &stop).unwrap();
    train(&c, &opts(&staged, true, None), &stop).unwrap();
    let (dev, cpu_params) = (actor_params(&straight), actor_params(&cpu));
    assert_eq!(dev, actor_params(&staged), "the resumed device run");
    assert_eq!(
        common::metrics_without_timing(&straight),
        common::metrics_without_timing(&staged)
    );
    let worst = dev
        .iter()
        .zip(&cpu_params)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!("device vs CPU learner after 150 updates: worst actor difference {worst:.3e}");
    assert!(worst < 1e-3, "device vs CPU learner: {worst}");
}

/// `a == b` bit for bit, or the first element that differs.
fn assert_same(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    if let Some(i) = (0..a.len()).find(|&i| a[i].to_bits() != b[i].to_bits()) {
        panic!(
            "{what}: element {i} of {} differs: {} vs {}",
            a.len(),
            a[i],
            b[i]
        );
    }
}

/// The latest checkpoint's replay buffer of the run in `out`.
fn replay_of(out: &Path, c: &Config) -> mavtrack::sac::ReplayBuffer {
    let sim = mavtrack::env::SimParams::from_config(c);
    let like = mavtrack::sac::ReplayBuffer::new(
        c.sac.buffer_size,
        sim.actor_obs_dim(),
        sim.command_obs_dim(),
        mavtrack::env::CRITIC_OBS_DIM,
    );
    let d = mavtrack::sac::checkpoint::checkpoint_dir(&out.join("ckpt"), "latest")
        .unwrap()
        .expect("a latest checkpoint");
    mavtrack::sac::checkpoint::read_replay(&d.join("replay.bin"), &like).unwrap()
}

/// The resident arrangement (`backend = "wgpu"`, `train.learner = "device"`: environments,
/// acting, replay ring and updates on one device, lavapipe in CI, several steps per command
/// buffer): its replay ring, read back into the checkpoint, holds bit for bit what the host
/// stores from the same device environments over the warm-up (uniform actions from the same
/// counters), and its first learned actions stay within f32 rounding of the host's; a
/// resident run stopped and resumed equals an uninterrupted one bit for bit.
#[test]
fn a_resident_device_run_stores_what_the_host_stores_and_resumes_exactly() {
    if common::gpu_context("the resident device learner").is_none() {
        return;
    }
    let mut c = tiny_config();
    c.backend = mavtrack::config::Backend::Wgpu;
    c.train.budget_updates = 100;
    c.train.steps_per_submit = 7; // a submission boundary inside metrics and checkpoint periods
    let stop = AtomicBool::new(false);
    let host = dir("resident-host");
    train(&c, &opts(&host, false, None), &stop).unwrap();
    c.train.learner = mavtrack::config::Learner::Device;
    let straight = dir("resident-straight");
    let s = train(&c, &opts(&straight, false, None), &stop).unwrap();
    assert_eq!(s.progress.updates, 100);
    let (a, b) = (replay_of(&host, &c), replay_of(&straight, &c));
    assert_eq!((a.len, a.head), (b.len, b.head));
    let w = c.train.warmup_steps as usize;
    let rows = |v: &[f32], width: usize, r: std::ops::Range<usize>| {
        v[r.start * width..r.end * width].to_vec()
    };
    let (h, t, cd) = (a.obs_dim, a.tail_dim(), a.critic_dim);
    assert_same(
        &rows(&a.actions, 4, 0..w),
        &rows(&b.actions, 4, 0..w),
        "warm-up u",
    );
    assert_same(&rows(&a.obs, h, 0..w), &rows(&b.obs, h, 0..w), "warm-up o");
    assert_same(
        &rows(&a.next_tail, t, 0..w),
        &rows(&b.next_tail, t, 0..w),
        "warm-up o' tail",
    );
    assert_same(
        &rows(&a.critic_obs, cd, 0..w),
        &rows(&b.critic_obs, cd, 0..w),
        "warm-up o_c",
    );
    assert_same(
        &rows(&a.next_critic_obs, cd, 0..w),
        &rows(&b.next_critic_obs, cd, 0..w),
        "warm-up o_c'",
    );
    assert_same(&a.rewards[..w], &b.rewards[..w], "warm-up r");
    assert_eq!(a.flags, b.flags, "flags");
    assert!(
        a.flags[..w].iter().any(|&f| f != 0),
        "the warm-up ends episodes"
    );
    // The first step after the warm-up: the initial actor on the device and on the host.
    let n = c.train.num_envs;
    let first = rows(&a.actions, 4, w..w + n);
    let worst = first
        .iter()
        .zip(rows(&b.actions, 4, w..w + n))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "first learned actions differ by {worst}");

    let staged = dir("resident-staged");
    train(&c, &opts(&staged, false, Some(40)), &stop).unwrap();
    train(&c, &opts(&staged, true, None), &stop).unwrap();
    assert_eq!(
        actor_params(&straight),
        actor_params(&staged),
        "the resumed resident run"
    );
    assert_eq!(
        common::metrics_without_timing(&straight),
        common::metrics_without_timing(&staged)
    );
    let (x, y) = (replay_of(&straight, &c), replay_of(&staged, &c));
    assert_same(&x.obs, &y.obs, "the resumed run's replay");
    assert_eq!(x.flags, y.flags);
}

/// The error clip is the policy's own sensor: it is recorded in the file and applied whatever
/// the evaluating config says; a file from before the clip has none, and a bad one is refused.
#[test]
fn an_error_clip_travels_with_the_policy() {
    use mavtrack::env::SimParams;
    use mavtrack::sac::policy::PolicyMeta;
    let mut c = Config::default();
    c.task.error_clip = 3.0;
    let sim = SimParams::from_config(&c);
    let p = Policy::new(
        random_actor(sim.actor_obs_dim()),
        &sim,
        [0.25, 0.25, 0.25, 1.0],
        Default::default(),
    );
    let loaded = saved_and_loaded(&p, "error_clip");
    assert_eq!(loaded.meta.error_clip, 3.0);
    let fitted = loaded.fitted_sim(&Config::default()).unwrap();
    assert_eq!(
        fitted.error_clip, 3.0,
        "the policy's clip, not the config's 0"
    );
    let mut json = serde_json::to_value(&loaded.meta).unwrap();
    json.as_object_mut().unwrap().remove("error_clip");
    let old: PolicyMeta = serde_json::from_value(json).unwrap();
    assert_eq!(old.error_clip, 0.0);
    let mut bad = loaded.meta.clone();
    bad.error_clip = -1.0;
    let err = bad.validate().unwrap_err().to_string();
    assert!(
        err.contains("error_clip = -1: must be in [0, 1000]"),
        "{err}"
    );
}
