//! Replay buffer: wrap-around, the next-observation reconstruction, flags, and uniform sampling.

use mavtrack::config::Config;
use mavtrack::env::{BatchedEnv, CpuEnv, StepOut};
use mavtrack::rng::CounterRng;
use mavtrack::sac::replay::NStep;
use mavtrack::sac::{Batch, ReplayBuffer};

fn push_n(r: &mut ReplayBuffer, from: usize, n: usize) {
    for k in from..from + n {
        let obs: Vec<f32> = (0..6).map(|j| (k * 10 + j) as f32).collect();
        let mut next = obs[3..].to_vec();
        next.extend([k as f32 + 0.5; 3]);
        r.push(
            &obs,
            &[k as f32; 9],
            &[k as f32; 4],
            k as f32,
            k % 3 == 0,
            k % 3 == 1,
            &next,
            &[-(k as f32); 9],
        );
    }
}

#[test]
fn ring_wraps_around_and_overwrites_the_oldest() {
    let mut r = ReplayBuffer::new(5, 6, 0, 9);
    push_n(&mut r, 0, 3);
    assert_eq!((r.len, r.head), (3, 3));
    push_n(&mut r, 3, 4); // 7 pushed into 5 slots
    assert_eq!((r.len, r.head), (5, 2));
    // Slots 0 and 1 now hold transitions 5 and 6; slot 2 still holds transition 2.
    assert_eq!(r.rewards, vec![5.0, 6.0, 2.0, 3.0, 4.0]);
    let mut b = Batch::default();
    r.gather(&[0, 2], &mut b);
    assert_eq!(b.rewards, vec![5.0, 2.0]);
    assert_eq!(&b.obs[..6], &[50.0, 51.0, 52.0, 53.0, 54.0, 55.0]);
    assert_eq!(&b.next_obs[..6], &[53.0, 54.0, 55.0, 5.5, 5.5, 5.5]);
    assert_eq!(&b.next_critic_obs[9..18], &[-2.0; 9]);
    // Terminated (k % 3 == 0) cuts the bootstrap; truncated (k % 3 == 1) does not.
    r.gather(&[3, 4], &mut b); // k = 3 (terminated), k = 4 (truncated)
    assert_eq!(b.terminated, vec![1.0, 0.0]);
    assert!(r.bytes() > 0);
}

#[test]
fn n_step_returns_sum_an_environments_rewards_up_to_its_episode_end_and_the_ring_head() {
    // Two environments, six steps, pushed step by step in environment order (slot 2 t + e)
    // into a ring of exactly 12 slots. Environment 0 truncates at t = 3, environment 1
    // terminates at t = 2; rewards r(e, t) = 1 + 10 e + t.
    let mut r = ReplayBuffer::new(12, 6, 0, 9);
    let id = |e: usize, t: usize| (100 * e + t) as f32;
    let rew = |e: usize, t: usize| 1.0 + 10.0 * e as f32 + t as f32;
    for t in 0..6 {
        for e in 0..2 {
            let obs: Vec<f32> = (0..6).map(|j| 10.0 * id(e, t) + j as f32).collect();
            let mut next = obs[3..].to_vec();
            next.extend([id(e, t) + 0.5; 3]);
            let (term, trunc) = ((e, t) == (1, 2), (e, t) == (0, 3));
            let (c, a, nc) = ([id(e, t); 9], [id(e, t); 4], [-id(e, t); 9]);
            r.push(&obs, &c, &a, rew(e, t), term, trunc, &next, &nc);
        }
    }
    let ns = NStep {
        n: 3,
        stride: 2,
        gamma: 0.5,
    };
    let rows = [0, 4, 1, 3, 8, 10];
    let mut b = Batch::default();
    r.gather_n(&rows, ns, &mut b);
    // Per row: its first transition (e, t), the rewards summed, the last transition summed,
    // whether that one terminated.
    let want = [
        // three steps
        ((0, 0), 3, [rew(0, 0), rew(0, 1), rew(0, 2)], (0, 2), 0.0),
        // cut by the truncation at t = 3
        ((0, 2), 2, [rew(0, 2), rew(0, 3), 0.0], (0, 3), 0.0),
        // ends on the termination
        ((1, 0), 3, [rew(1, 0), rew(1, 1), rew(1, 2)], (1, 2), 1.0),
        // cut by the termination
        ((1, 1), 2, [rew(1, 1), rew(1, 2), 0.0], (1, 2), 1.0),
        // cut by the ring head
        ((0, 4), 2, [rew(0, 4), rew(0, 5), 0.0], (0, 5), 0.0),
        // the newest transition of environment 0
        ((0, 5), 1, [rew(0, 5), 0.0, 0.0], (0, 5), 0.0),
    ];
    let after = |(e, t): (usize, usize)| {
        let o = 10.0 * id(e, t);
        let tail = id(e, t) + 0.5;
        [o + 3.0, o + 4.0, o + 5.0, tail, tail, tail]
    };
    for (row, &(first, k, rs, last, term)) in want.iter().enumerate() {
        let ret = rs[0] + 0.5 * rs[1] + 0.25 * rs[2];
        assert_eq!(b.steps[row], k, "row {row}");
        assert!(
            (b.rewards[row] - ret).abs() < 1e-6,
            "row {row}: {}",
            b.rewards[row]
        );
        assert_eq!(b.terminated[row], term, "row {row}");
        // The target bootstraps from the observation after the last transition summed; the
        // next observation (the CAPS temporal term's) stays the one after the first.
        let (o, n) = (row * 6..row * 6 + 6, row * 9..row * 9 + 9);
        assert_eq!(&b.bootstrap_obs[o.clone()], &after(last), "row {row}");
        assert_eq!(
            &b.bootstrap_critic_obs[n.clone()],
            &[-id(last.0, last.1); 9]
        );
        assert_eq!(&b.next_obs[o], &after(first), "row {row}");
        assert_eq!(&b.next_critic_obs[n], &[-id(first.0, first.1); 9]);
    }
    // The row's own observation and action are the first transition's.
    assert_eq!((b.obs[6], b.actions[4]), (10.0 * id(0, 2), id(0, 2)));
    // One step is the plain gather, bootstrapping from the next observation.
    let (mut one, mut plain) = (Batch::default(), Batch::default());
    r.gather_n(&rows, NStep { n: 1, ..ns }, &mut one);
    r.gather(&rows, &mut plain);
    assert_eq!(one, plain);
    assert!(plain.steps.iter().all(|&k| k == 1) && plain.bootstrap_obs.is_empty());
    assert_eq!(
        plain.bootstrap(),
        (&plain.next_obs[..], &plain.next_critic_obs[..])
    );
}

#[test]
fn sampling_is_uniform_over_the_stored_transitions() {
    let mut r = ReplayBuffer::new(10, 6, 0, 9);
    push_n(&mut r, 0, 10);
    let mut rng = CounterRng::new(5, 5);
    let (mut idx, mut b) = (Vec::new(), Batch::default());
    let mut counts = [0usize; 10];
    for _ in 0..2000 {
        r.sample(50, &mut rng, &mut idx, &mut b);
        idx.iter().for_each(|&i| counts[i] += 1);
    }
    // 100k draws: each slot expects 10k; 5 sigma is about 470.
    let chi2: f64 = counts
        .iter()
        .map(|&c| (c as f64 - 10_000.0).powi(2) / 10_000.0)
        .sum();
    assert!(chi2 < 30.0, "chi-square {chi2} over 9 dof: {counts:?}");
}

#[test]
fn stored_next_observation_equals_the_environments_final_observation() {
    next_observation_round_trips(false, false, false);
}

#[test]
fn stored_next_observation_keeps_the_observed_command_state() {
    next_observation_round_trips(true, false, false);
}

#[test]
fn stored_next_observation_keeps_the_observed_attitude() {
    next_observation_round_trips(true, true, false);
}

#[test]
fn stored_next_observation_keeps_the_filters_estimates() {
    next_observation_round_trips(true, true, true);
}

/// Every transition's reconstructed o' equals the environment's final observation, across
/// auto-resets, with or without the command state (and the attitude, and the filter's
/// estimates) after the history.
fn next_observation_round_trips(observe_command: bool, observe_attitude: bool, filter: bool) {
    let mut c = Config::default();
    c.task.observe_command = observe_command;
    c.task.observe_attitude = observe_attitude;
    c.task.observe_filter = filter;
    let n = 8;
    let mut env = CpuEnv::new(&c, n, Some(1)).unwrap();
    let sim = *env.sim();
    let (h, extra) = (sim.actor_obs_dim(), sim.actor_obs_dim() - sim.history_dim());
    let want = match (observe_command, observe_attitude, filter) {
        (false, _, _) => 0,
        (true, false, _) => 5,
        (true, true, false) => 8,
        (true, true, true) => 14,
    };
    assert_eq!(extra, want);
    let mut out = StepOut::new(n, &sim);
    env.reset(2, &mut out).unwrap();
    let mut r = ReplayBuffer::new(10_000, h, extra, 9);
    let mut rng = CounterRng::new(0, 0);
    let mut acts = vec![0.0f32; n * 4];
    let mut finals = Vec::new();
    // Short episodes so auto-resets happen.
    for _ in 0..300 {
        rng.fill_uniform(&mut acts);
        acts.iter_mut().for_each(|a| *a = 2.0 * *a - 1.0);
        let prev = out.clone();
        env.step(&acts, &mut out).unwrap();
        for i in 0..n {
            let inf = out.info[i];
            r.push(
                prev.actor(i),
                prev.critic(i),
                &acts[i * 4..i * 4 + 4],
                inf.reward,
                inf.terminated(),
                inf.truncated(),
                &out.final_actor_obs[i * h..(i + 1) * h],
                &out.final_critic_obs[i * 9..(i + 1) * 9],
            );
            finals.push((out.final_actor_obs[i * h..(i + 1) * h].to_vec(), inf.done()));
        }
    }
    let all: Vec<usize> = (0..r.len).collect();
    let mut b = Batch::default();
    r.gather(&all, &mut b);
    let mut resets = 0;
    for (k, (f, done)) in finals.iter().enumerate() {
        assert_eq!(&b.next_obs[k * h..(k + 1) * h], &f[..], "transition {k}");
        resets += usize::from(*done);
    }
    assert!(resets > 0, "the check must cross auto-resets");
    // The replay file keeps the extra values and reads back equal.
    let path = std::env::temp_dir().join(format!(
        "mavtrack_replay_{}_{observe_command}_{observe_attitude}_{filter}.bin",
        std::process::id()
    ));
    let like = ReplayBuffer::new(r.capacity, r.obs_dim, r.extra_dim, r.critic_dim);
    mavtrack::sac::checkpoint::write_replay(&path, &r).unwrap();
    assert_eq!(
        mavtrack::sac::checkpoint::read_replay(&path, &like).unwrap(),
        r
    );
    std::fs::remove_file(&path).ok();
}

/// A damaged replay file is refused before anything is allocated, with the file, its size and
/// what its header implies: truncated, a header claiming a huge capacity or other widths.
#[test]
fn damaged_replay_files_are_refused_naming_the_file_and_sizes() {
    use mavtrack::sac::checkpoint::{read_replay, write_replay};
    let mut r = ReplayBuffer::new(100, 45, 0, 9);
    for k in 0..30 {
        let o: Vec<f32> = (0..45).map(|i| (k * 45 + i) as f32).collect();
        let mut next = o[3..].to_vec();
        next.extend([1.0, 2.0, 3.0]);
        r.push(
            &o, &[0.5; 9], &[0.1; 4], 1.0, false, false, &next, &[0.25; 9],
        );
    }
    let like = ReplayBuffer::new(100, 45, 0, 9);
    let path = std::env::temp_dir().join(format!(
        "mavtrack_replay_damaged_{}.bin",
        std::process::id()
    ));
    write_replay(&path, &r).unwrap();
    let good = std::fs::read(&path).unwrap();
    assert_eq!(read_replay(&path, &like).unwrap(), r);
    let err_of = |bytes: &[u8], like: &ReplayBuffer| {
        std::fs::write(&path, bytes).unwrap();
        format!("{:#}", read_replay(&path, like).unwrap_err())
    };
    let name = path.display().to_string();
    // Truncated: in the data, and inside the header.
    let err = err_of(&good[..good.len() - 100], &like);
    assert!(
        err.contains(&name)
            && err.contains(&format!("{} bytes", good.len() - 100))
            && err.contains(&good.len().to_string()),
        "{err}"
    );
    let err = err_of(&good[..20], &like);
    assert!(err.contains(&name) && err.contains("truncated"), "{err}");
    // A header claiming capacity 2^63.
    let mut huge = good.clone();
    huge[8..16].copy_from_slice(&(1u64 << 63).to_le_bytes());
    let err = err_of(&huge, &like);
    assert!(
        err.contains(&name) && err.contains("9223372036854775808"),
        "{err}"
    );
    // A length beyond the capacity, and a file of another run's widths.
    let mut long = good.clone();
    long[40..48].copy_from_slice(&1000u64.to_le_bytes());
    assert!(err_of(&long, &like).contains("corrupt replay header"));
    let err = err_of(&good, &ReplayBuffer::new(100, 50, 5, 9));
    assert!(err.contains("the run's config gives"), "{err}");
    // Trailing garbage is not a replay file either.
    let err = err_of(&[&good[..], &[0u8; 7]].concat(), &like);
    assert!(err.contains("truncated or corrupt"), "{err}");
    std::fs::remove_file(&path).ok();
}
