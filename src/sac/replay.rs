//! The replay buffer: a ring of transitions, sampled uniformly.
//!
//! The next actor observation is not stored whole: its history part is always the stored
//! history shifted by one entry plus the newest noisy error (also across an auto-reset,
//! because the environment reports the pre-reset final observation), so only its newest
//! error and the `extra_dim` values after the history (the command state, if observed) are
//! kept. That keeps a transition at 3H + E + 3 + E + 9 + 9 + 4 + 2 floats (288 bytes for
//! H = 15, E = 0) instead of 6H + 2E + 24.
//! Terminations and truncations are stored apart: only terminations cut the bootstrap.
//!
//! n-step returns (`sac.n_step`): a sampled row's reward is the discounted sum of up to n
//! rewards of its environment, `r_t + gamma r_{t+1} + ... + gamma^(K-1) r_{t+K-1}`, and its
//! next observation the one after the K-th transition; K < n where the episode ends (a
//! termination or a truncation) or the ring holds no later transition. The environment's
//! next transition is `stride` slots on (the loop pushes one transition per environment per
//! step, in environment order).

use crate::rng::CounterRng;

/// A stored transition's flags: bit 0 terminated, bit 1 truncated.
pub fn transition_flags(terminated: bool, truncated: bool) -> u8 {
    u8::from(terminated) | (u8::from(truncated) << 1)
}

/// A sampled minibatch, flat row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub len: usize,
    /// Actor observations o, `[B, 3H + E]`.
    pub obs: Vec<f32>,
    /// Critic observations o_c, `[B, 9]`.
    pub critic_obs: Vec<f32>,
    /// Actions u, `[B, 4]`.
    pub actions: Vec<f32>,
    /// Rewards r, `[B]`.
    pub rewards: Vec<f32>,
    /// 1 where the transition terminated (no bootstrap), `[B]`.
    pub terminated: Vec<f32>,
    /// Next actor observations o', `[B, 3H + E]`.
    pub next_obs: Vec<f32>,
    /// Next critic observations o_c', `[B, 9]`.
    pub next_critic_obs: Vec<f32>,
    /// Rewards summed into `rewards`, K (1 without n-step returns): the bootstrap's discount
    /// is gamma^K, `[B]`.
    pub steps: Vec<u32>,
    /// With n-step returns, the actor observation after the K-th transition, where the
    /// target bootstraps, `[B, 3H + E]`; empty with one-step returns (then `next_obs`).
    /// `next_obs` stays the one-step next observation, which the CAPS temporal term reads.
    pub bootstrap_obs: Vec<f32>,
    /// Its critic observation, `[B, 9]`; empty with one-step returns.
    pub bootstrap_critic_obs: Vec<f32>,
}

impl Batch {
    /// The actor and critic observations the target bootstraps from: after the K-th
    /// transition (n-step returns) or the next one.
    pub fn bootstrap(&self) -> (&[f32], &[f32]) {
        if self.bootstrap_obs.is_empty() {
            (&self.next_obs, &self.next_critic_obs)
        } else {
            (&self.bootstrap_obs, &self.bootstrap_critic_obs)
        }
    }
}

/// How rows are sampled: `n` rewards at most (1: one-step returns), the environment's next
/// transition `stride` slots on, discount `gamma`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NStep {
    /// Rewards per return, at least 1.
    pub n: usize,
    /// Slots between an environment's consecutive transitions (the number of environments).
    pub stride: usize,
    /// Discount gamma.
    pub gamma: f32,
}

impl NStep {
    /// One-step returns.
    pub const ONE: NStep = NStep {
        n: 1,
        stride: 1,
        gamma: 1.0,
    };
}

/// Fixed-capacity ring of transitions.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    /// Capacity, transitions.
    pub capacity: usize,
    /// Actor observation width 3H + E.
    pub obs_dim: usize,
    /// Values E after the history, stored for both o and o' (0: the history alone).
    pub extra_dim: usize,
    /// Critic observation width.
    pub critic_dim: usize,
    /// Transitions stored (<= capacity).
    pub len: usize,
    /// Next slot to write.
    pub head: usize,
    /// `[cap, 3H + E]`.
    pub obs: Vec<f32>,
    /// The part of the next observation that is not o shifted: its newest noisy error and
    /// its E extra values, `[cap, 3 + E]`.
    pub next_tail: Vec<f32>,
    /// `[cap, 9]`.
    pub critic_obs: Vec<f32>,
    /// `[cap, 9]`.
    pub next_critic_obs: Vec<f32>,
    /// `[cap, 4]`.
    pub actions: Vec<f32>,
    /// `[cap]`.
    pub rewards: Vec<f32>,
    /// `[cap]`: bit 0 terminated, bit 1 truncated.
    pub flags: Vec<u8>,
}

impl ReplayBuffer {
    /// An empty buffer for observations of `obs_dim` values, the last `extra_dim` of them
    /// after the history. Memory is allocated lazily as it fills.
    pub fn new(capacity: usize, obs_dim: usize, extra_dim: usize, critic_dim: usize) -> Self {
        assert!(
            capacity > 0 && obs_dim >= extra_dim + 3 && (obs_dim - extra_dim).is_multiple_of(3)
        );
        ReplayBuffer {
            capacity,
            obs_dim,
            extra_dim,
            critic_dim,
            len: 0,
            head: 0,
            obs: Vec::new(),
            next_tail: Vec::new(),
            critic_obs: Vec::new(),
            next_critic_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            flags: Vec::new(),
        }
    }

    /// Bytes one stored transition takes (a full buffer holds `capacity` of them).
    pub fn bytes_per_transition(&self) -> usize {
        4 * (self.obs_dim + self.tail_dim() + 2 * self.critic_dim + 4 + 1) + 1
    }

    /// Bytes held by the stored data.
    pub fn bytes(&self) -> usize {
        4 * (self.obs.len()
            + self.next_tail.len()
            + self.critic_obs.len()
            + self.next_critic_obs.len()
            + self.actions.len()
            + self.rewards.len())
            + self.flags.len()
    }

    /// Store one transition. The history of `next_obs` must be that of `obs` shifted by one
    /// entry plus a new one (what the environment's `final_actor_obs` is); only its newest
    /// entry and the extra values are kept.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        obs: &[f32],
        critic_obs: &[f32],
        action: &[f32],
        reward: f32,
        terminated: bool,
        truncated: bool,
        next_obs: &[f32],
        next_critic_obs: &[f32],
    ) {
        let (h, c, t) = (self.obs_dim, self.critic_dim, self.tail_dim());
        let hd = h - self.extra_dim;
        debug_assert_eq!(
            &next_obs[..hd - 3],
            &obs[3..hd],
            "next_obs's history must be obs's shifted by one entry"
        );
        let flags = transition_flags(terminated, truncated);
        if self.len < self.capacity && self.head == self.len {
            self.obs.extend_from_slice(obs);
            self.next_tail.extend_from_slice(&next_obs[h - t..]);
            self.critic_obs.extend_from_slice(critic_obs);
            self.next_critic_obs.extend_from_slice(next_critic_obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.flags.push(flags);
        } else {
            let i = self.head;
            self.obs[i * h..(i + 1) * h].copy_from_slice(obs);
            self.next_tail[i * t..(i + 1) * t].copy_from_slice(&next_obs[h - t..]);
            self.critic_obs[i * c..(i + 1) * c].copy_from_slice(critic_obs);
            self.next_critic_obs[i * c..(i + 1) * c].copy_from_slice(next_critic_obs);
            self.actions[i * 4..(i + 1) * 4].copy_from_slice(action);
            self.rewards[i] = reward;
            self.flags[i] = flags;
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Advance over `n` slots written elsewhere (the device ring): the head and fill move and
    /// the flags grow to the fill; the transitions' arrays are not touched (they are read back
    /// from the device before the host uses them).
    pub fn advance_slots(&mut self, n: usize) {
        self.head = (self.head + n) % self.capacity;
        self.len = (self.len + n).min(self.capacity);
        self.flags.resize(self.len, 0);
    }

    /// Width of the stored next-observation tail, 3 + E.
    pub fn tail_dim(&self) -> usize {
        3 + self.extra_dim
    }

    /// Write rows `idx` into `out` (one-step returns).
    pub fn gather(&self, idx: &[usize], out: &mut Batch) {
        self.gather_n(idx, NStep::ONE, out);
    }

    /// The slot of the last transition of row `i`'s n-step return, the discounted sum of
    /// its rewards, and their number K (`(i, r_i, 1)` for one-step returns).
    fn n_step_return(&self, i: usize, ns: NStep) -> (usize, f32, u32) {
        // Pushes since slot i was written: the slot `m` on was written m pushes after it.
        let age = (self.head + self.capacity - 1 - i) % self.capacity;
        let (mut last, mut ret, mut disc, mut k) = (i, self.rewards[i], ns.gamma, 1);
        while k < ns.n && self.flags[last] & 3 == 0 && age >= k * ns.stride {
            last = (last + ns.stride) % self.capacity;
            ret += disc * self.rewards[last];
            disc *= ns.gamma;
            k += 1;
        }
        (last, ret, k as u32)
    }

    /// Write rows `idx` into `out` with `ns`'s returns.
    pub fn gather_n(&self, idx: &[usize], ns: NStep, out: &mut Batch) {
        let (h, c, t, b) = (self.obs_dim, self.critic_dim, self.tail_dim(), idx.len());
        let hd = h - self.extra_dim;
        out.len = b;
        out.obs.resize(b * h, 0.0);
        out.next_obs.resize(b * h, 0.0);
        out.critic_obs.resize(b * c, 0.0);
        out.next_critic_obs.resize(b * c, 0.0);
        out.actions.resize(b * 4, 0.0);
        out.rewards.resize(b, 0.0);
        out.terminated.resize(b, 0.0);
        out.steps.resize(b, 1);
        let n_step = ns.n > 1;
        out.bootstrap_obs
            .resize(if n_step { b * h } else { 0 }, 0.0);
        out.bootstrap_critic_obs
            .resize(if n_step { b * c } else { 0 }, 0.0);
        // The observation after slot j: its history is j's shifted, then j's stored tail.
        let next_of = |j: usize, dst: &mut [f32]| {
            dst[..hd - 3].copy_from_slice(&self.obs[j * h + 3..j * h + hd]);
            dst[h - t..].copy_from_slice(&self.next_tail[j * t..(j + 1) * t]);
        };
        for (r, &i) in idx.iter().enumerate() {
            out.obs[r * h..(r + 1) * h].copy_from_slice(&self.obs[i * h..(i + 1) * h]);
            next_of(i, &mut out.next_obs[r * h..(r + 1) * h]);
            out.critic_obs[r * c..(r + 1) * c]
                .copy_from_slice(&self.critic_obs[i * c..(i + 1) * c]);
            out.next_critic_obs[r * c..(r + 1) * c]
                .copy_from_slice(&self.next_critic_obs[i * c..(i + 1) * c]);
            out.actions[r * 4..(r + 1) * 4].copy_from_slice(&self.actions[i * 4..(i + 1) * 4]);
            let (last, ret, k) = self.n_step_return(i, ns);
            if n_step {
                next_of(last, &mut out.bootstrap_obs[r * h..(r + 1) * h]);
                out.bootstrap_critic_obs[r * c..(r + 1) * c]
                    .copy_from_slice(&self.next_critic_obs[last * c..(last + 1) * c]);
            }
            out.rewards[r] = ret;
            out.terminated[r] = f32::from(self.flags[last] & 1);
            out.steps[r] = k;
        }
    }

    /// Sample `batch` rows uniformly with replacement (one-step returns).
    pub fn sample(
        &self,
        batch: usize,
        rng: &mut CounterRng,
        idx: &mut Vec<usize>,
        out: &mut Batch,
    ) {
        self.sample_n(batch, NStep::ONE, rng, idx, out);
    }

    /// Sample `batch` rows uniformly with replacement, with `ns`'s returns.
    pub fn sample_n(
        &self,
        batch: usize,
        ns: NStep,
        rng: &mut CounterRng,
        idx: &mut Vec<usize>,
        out: &mut Batch,
    ) {
        assert!(self.len > 0, "sampling an empty replay buffer");
        idx.resize(batch, 0);
        rng.fill_index(self.len, idx);
        self.gather_n(idx, ns, out);
    }
}
