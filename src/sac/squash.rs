//! The tanh-squashed Gaussian policy head: reparameterised sample, log-probability, and their
//! gradients with respect to the actor's outputs (mean and log-std).
//!
//! For each action channel j, with the actor head `[mu, log_std_raw]`:
//! ```text
//! ls = clamp(log_std_raw, ls_min, ls_max),  sigma = exp(ls)
//! u  = mu + sigma eps,  eps ~ N(0, 1)          (reparameterisation)
//! a  = tanh(u)
//! log pi = sum_j [ -eps_j^2 / 2 - ls_j - ln(2 pi) / 2 - ln(1 - a_j^2 + 1e-6) ]
//! ```
//! (the last term is the change of variables through tanh, as in SAC, Haarnoja et al. 2018,
//! appendix C, with SB3's 1e-6 guard).

/// Action channels.
pub const ACT: usize = 4;

/// ln(2 pi) / 2.
pub const LN_2PI_HALF: f32 = 0.918_938_5;
/// The guard inside the tanh correction's logarithm (SB3's).
pub const GUARD: f32 = 1e-6;

/// A batch of samples and what their backward pass needs.
#[derive(Clone, Debug, Default)]
pub struct Squashed {
    /// Actions `a = tanh(u)`, `[B, 4]`.
    pub a: Vec<f32>,
    /// `log pi(a | o)`, `[B]`.
    pub log_pi: Vec<f32>,
    sigma: Vec<f32>,
    eps: Vec<f32>,
    in_range: Vec<bool>,
}

/// Sample from the head `[B, 8]` (`[mu(4), log_std_raw(4)]` per row) with noise `eps` `[B, 4]`.
pub fn sample(head: &[f32], eps: &[f32], ls_range: [f32; 2], out: &mut Squashed) {
    let b = eps.len() / ACT;
    assert_eq!(head.len(), b * 2 * ACT);
    out.a.resize(b * ACT, 0.0);
    out.log_pi.resize(b, 0.0);
    out.sigma.resize(b * ACT, 0.0);
    out.eps.clear();
    out.eps.extend_from_slice(eps);
    out.in_range.resize(b * ACT, true);
    for i in 0..b {
        let mut lp = 0.0f32;
        for j in 0..ACT {
            let mu = head[i * 2 * ACT + j];
            let raw = head[i * 2 * ACT + ACT + j];
            let ls = raw.clamp(ls_range[0], ls_range[1]);
            let sigma = ls.exp();
            let e = eps[i * ACT + j];
            let a = (mu + sigma * e).tanh();
            lp += -0.5 * e * e - ls - LN_2PI_HALF - (1.0 - a * a + GUARD).ln();
            let k = i * ACT + j;
            out.a[k] = a;
            out.sigma[k] = sigma;
            out.in_range[k] = raw >= ls_range[0] && raw <= ls_range[1];
        }
        out.log_pi[i] = lp;
    }
}

/// The deterministic action `tanh(mu)` of each row of a head `[B, 8]`.
pub fn mean_action(head: &[f32], out: &mut [f32]) {
    for (row, a) in head.chunks_exact(2 * ACT).zip(out.chunks_exact_mut(ACT)) {
        for j in 0..ACT {
            a[j] = row[j].tanh();
        }
    }
}

/// Chain rule from `dL/da` (`[B, 4]`) and `dL/dlog_pi` (`[B]`) to `dL/dhead` (`[B, 8]`).
pub fn backward(s: &Squashed, d_a: &[f32], d_log_pi: &[f32], d_head: &mut [f32]) {
    let b = s.log_pi.len();
    assert_eq!(d_a.len(), b * ACT);
    assert_eq!(d_head.len(), b * 2 * ACT);
    for i in 0..b {
        for j in 0..ACT {
            let k = i * ACT + j;
            let a = s.a[k];
            let one_m_a2 = 1.0 - a * a;
            // d log pi / d u through the tanh correction term.
            let dlogpi_du = 2.0 * a * one_m_a2 / (one_m_a2 + GUARD);
            let d_u = d_a[k] * one_m_a2 + d_log_pi[i] * dlogpi_du;
            let d_ls = d_u * s.sigma[k] * s.eps[k] - d_log_pi[i];
            d_head[i * 2 * ACT + j] = d_u;
            d_head[i * 2 * ACT + ACT + j] = if s.in_range[k] { d_ls } else { 0.0 };
        }
    }
}
