//! The training model, paper eqs. 1-3: rigid-body translation under thrust, attitude driven
//! directly by the commanded body rates, the thrust integrator with saturation, and the
//! control delay, zero-order held over one sampling period.
//!
//! Within a constant-input segment the attitude is rotated exactly (`q <- q exp(h w / 2)`),
//! the thrust follows `clip(f0 + lambda t)` exactly, and translation is integrated with RK4
//! sub-steps. Because the acceleration depends on time only (through R(t) and f(t)), RK4
//! reduces to Simpson's rule for v and to a third-order-exact update for p.

use super::params::{thrust_rate_mapping, SimParams};
use super::state::{EnvState, EpisodeParams};
use crate::limits::CMD_BUF_LEN;
use crate::math::{add, body_z, quat_exp_rate, quat_mul, quat_normalize, scale, Quat, Vec3};

/// A command `[w_x, w_y, w_z, lambda]` in rad/s and N/s.
pub type Command = [f32; 4];

/// Tracker acceleration, eq. 1: `p'' = R e3 f / (alpha m0) - g e3`.
#[inline]
pub fn acceleration(sim: &SimParams, alpha: f32, q: Quat, thrust: f32) -> Vec3 {
    accel_inv_mass(sim, 1.0 / (alpha * sim.nominal_mass), q, thrust)
}

/// [`acceleration`] with `1 / (alpha m0)` precomputed.
#[inline]
fn accel_inv_mass(sim: &SimParams, inv_mass: f32, q: Quat, thrust: f32) -> Vec3 {
    let a = scale(body_z(q), thrust * inv_mass);
    [a[0], a[1], a[2] - sim.gravity]
}

/// Thrust after `t` seconds of constant rate `lambda` from `f0`, eq. 2 with saturation.
#[inline]
pub fn thrust_after(sim: &SimParams, f0: f32, lambda: f32, t: f32) -> f32 {
    (f0 + lambda * t).clamp(sim.thrust_min, sim.thrust_max)
}

/// Map a normalised action in `[-1, 1]^4` to a command at thrust `thrust` N, saturating at
/// the actuator limits: `a w_max` rad/s and `a lambda_max s` N/s saturated at `lambda_max`,
/// with the thrust-rate mapping's scale `s`: 1 (absolute) or `max(f / (m0 g), 1)` (relative
/// above hover). The caller has checked the action is finite.
#[inline]
pub fn action_to_command(sim: &SimParams, action: [f32; 4], thrust: f32) -> Command {
    let a = action.map(|x| x.clamp(-1.0, 1.0));
    let lambda = if sim.thrust_rate_mapping == thrust_rate_mapping::RELATIVE_ABOVE_HOVER {
        // lambda_max a f_s / (m0 g), saturated, with f_s = max(f, m0 g).
        let f_s = thrust.max(sim.nominal_hover_thrust());
        (a[3] * sim.max_thrust_rate * f_s / sim.nominal_hover_thrust())
            .clamp(-sim.max_thrust_rate, sim.max_thrust_rate)
    } else {
        a[3] * sim.max_thrust_rate // thrust_rate_mapping::ABSOLUTE
    };
    [
        a[0] * sim.max_body_rate,
        a[1] * sim.max_body_rate,
        a[2] * sim.max_body_rate,
        lambda,
    ]
}

/// Integrate one segment of constant command `cmd` for `dur` seconds with `substeps` RK4
/// sub-steps. `hold_thrust` integrates with lambda = 0 (the authors' thrust lag).
#[inline]
pub fn integrate_segment(
    sim: &SimParams,
    alpha: f32,
    s: &mut EnvState,
    cmd: Command,
    dur: f32,
    hold_thrust: bool,
) {
    if dur <= 0.0 {
        return;
    }
    let w = [cmd[0], cmd[1], cmd[2]];
    let lambda = if hold_thrust { 0.0 } else { cmd[3] };
    let h = dur / sim.substeps as f32;
    let dq_half = quat_exp_rate(w, 0.5 * h);
    let inv_mass = 1.0 / (alpha * sim.nominal_mass);
    // The end of one sub-step is the start of the next: a1 becomes a0.
    let mut a0 = accel_inv_mass(sim, inv_mass, s.q, s.thrust);
    for _ in 0..sim.substeps {
        let f0 = s.thrust;
        let f_mid = thrust_after(sim, f0, lambda, 0.5 * h);
        let f1 = thrust_after(sim, f0, lambda, h);
        let q_mid = quat_normalize(quat_mul(s.q, dq_half));
        let q1 = quat_normalize(quat_mul(q_mid, dq_half));
        let a_mid = accel_inv_mass(sim, inv_mass, q_mid, f_mid);
        let a1 = accel_inv_mass(sim, inv_mass, q1, f1);
        // RK4 with a(t) independent of (p, v).
        let dp = add(
            scale(s.v, h),
            scale(add(a0, scale(a_mid, 2.0)), h * h / 6.0),
        );
        let dv = scale(add(add(a0, scale(a_mid, 4.0)), a1), h / 6.0);
        s.p = add(s.p, dp);
        s.v = add(s.v, dv);
        s.q = q1;
        s.thrust = f1;
        a0 = a1;
    }
}

/// Validation model, one segment: RK4 on (p, v, q, w_s) with the rate loop
/// `J w_s' = k_w (w - w_s) - w_s x J w_s` and `q' = q (0, w_s) / 2`; the thrust follows its
/// clipped ramp exactly.
pub fn integrate_segment_validation(
    sim: &SimParams,
    alpha: f32,
    s: &mut EnvState,
    cmd: Command,
    dur: f32,
) {
    if dur <= 0.0 {
        return;
    }
    let w_cmd = [cmd[0], cmd[1], cmd[2]];
    let lambda = cmd[3];
    let j = [sim.inertia_x, sim.inertia_y, sim.inertia_z];
    let inv_mass = 1.0 / (alpha * sim.nominal_mass);
    let n = sim.validation_substeps;
    let h = dur / n as f32;
    // Derivative of (v, q, w_s) given the thrust; p' = v is handled in the update.
    let deriv = |v: Vec3, q: Quat, w: Vec3, f: f32| -> (Vec3, Vec3, Quat, Vec3) {
        let a = accel_inv_mass(sim, inv_mass, q, f);
        let dq = quat_mul(q, [0.0, 0.5 * w[0], 0.5 * w[1], 0.5 * w[2]]);
        let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
        let gyro = crate::math::cross(w, jw);
        let dw = [
            (sim.rate_gain * (w_cmd[0] - w[0]) - gyro[0]) / j[0],
            (sim.rate_gain * (w_cmd[1] - w[1]) - gyro[1]) / j[1],
            (sim.rate_gain * (w_cmd[2] - w[2]) - gyro[2]) / j[2],
        ];
        (v, a, dq, dw)
    };
    let qadd = |q: Quat, d: Quat, k: f32| {
        [
            q[0] + k * d[0],
            q[1] + k * d[1],
            q[2] + k * d[2],
            q[3] + k * d[3],
        ]
    };
    for _ in 0..n {
        let f0 = s.thrust;
        let f_mid = thrust_after(sim, f0, lambda, 0.5 * h);
        let f1 = thrust_after(sim, f0, lambda, h);
        let (p0, v0, q0, w0) = (s.p, s.v, s.q, s.w_s);
        let (k1p, k1v, k1q, k1w) = deriv(v0, q0, w0, f0);
        let (k2p, k2v, k2q, k2w) = deriv(
            add(v0, scale(k1v, 0.5 * h)),
            qadd(q0, k1q, 0.5 * h),
            add(w0, scale(k1w, 0.5 * h)),
            f_mid,
        );
        let (k3p, k3v, k3q, k3w) = deriv(
            add(v0, scale(k2v, 0.5 * h)),
            qadd(q0, k2q, 0.5 * h),
            add(w0, scale(k2w, 0.5 * h)),
            f_mid,
        );
        let (k4p, k4v, k4q, k4w) = deriv(
            add(v0, scale(k3v, h)),
            qadd(q0, k3q, h),
            add(w0, scale(k3w, h)),
            f1,
        );
        let comb3 = |a: Vec3, b: Vec3, c: Vec3, d: Vec3| {
            scale(add(add(a, scale(b, 2.0)), add(scale(c, 2.0), d)), h / 6.0)
        };
        s.p = add(p0, comb3(k1p, k2p, k3p, k4p));
        s.v = add(v0, comb3(k1v, k2v, k3v, k4v));
        s.w_s = add(w0, comb3(k1w, k2w, k3w, k4w));
        let mut q = q0;
        for i in 0..4 {
            q[i] += h / 6.0 * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i]);
        }
        s.q = quat_normalize(q);
        s.thrust = f1;
    }
}

/// The command issued `j` steps ago: `j = 0` is the current one.
#[inline]
fn command_at(s: &EnvState, cmd: Command, j: u32) -> Command {
    if j == 0 {
        cmd
    } else {
        let b = 4 * (j as usize - 1);
        [
            s.cmd_hist[b],
            s.cmd_hist[b + 1],
            s.cmd_hist[b + 2],
            s.cmd_hist[b + 3],
        ]
    }
}

/// How a delay `delta` splits one step, eq. 3: `u(k - n)` acts for `first_dur` seconds, then
/// `u(k - n + 1)` for the rest of the step, with `n = ceil(delta / t_s)`.
/// `delta = 0` gives `n = 0` (the new command for the whole step); `delta = t_s` gives
/// `n = 1` with the whole step on the previous command.
/// `delta / t_s` within 1e-4 above a whole number rounds down to it (f32 round-off guard).
#[inline]
pub fn delay_split(sim: &SimParams, delay: f32) -> (u32, f32) {
    let x = delay / sim.ts;
    let n = ((x - 1e-4).ceil().max(0.0) as u32).min(CMD_BUF_LEN as u32);
    let tau = (n as f32 * sim.ts - delay).clamp(0.0, sim.ts);
    (n, sim.ts - tau)
}

/// Advance one sampling period under the new command `cmd` (the delay picks which commands
/// act), push `cmd` into the command history and count the step. Returns the new state and
/// the body rate acting at the end of the step.
pub fn advance(
    sim: &SimParams,
    ep: &EpisodeParams,
    state: &EnvState,
    cmd: Command,
) -> (EnvState, Vec3) {
    let mut s = *state;
    let active = if sim.model == 2 {
        // Validation model: the same delay split, each segment through the rate loop.
        let (n, first_dur) = delay_split(sim, ep.delay);
        integrate_segment_validation(sim, ep.alpha, &mut s, command_at(state, cmd, n), first_dur);
        let rest = sim.ts - first_dur;
        if n > 0 && rest > 0.0 {
            integrate_segment_validation(
                sim,
                ep.alpha,
                &mut s,
                command_at(state, cmd, n - 1),
                rest,
            );
        }
        // The body actually turns at w_s: that is the rate in y'.
        [s.w_s[0], s.w_s[1], s.w_s[2], 0.0]
    } else if sim.model == 0 {
        let (n, first_dur) = delay_split(sim, ep.delay);
        let first = command_at(state, cmd, n);
        integrate_segment(sim, ep.alpha, &mut s, first, first_dur, false);
        let rest = sim.ts - first_dur;
        if n > 0 && rest > 0.0 {
            let second = command_at(state, cmd, n - 1);
            integrate_segment(sim, ep.alpha, &mut s, second, rest, false);
            second
        } else {
            first
        }
    } else {
        // Authors' model: a whole-step delay and the thrust updated after the step.
        let n = ((ep.delay / sim.ts + 0.5).floor() as u32).min(CMD_BUF_LEN as u32);
        let c = command_at(state, cmd, n);
        integrate_segment(sim, ep.alpha, &mut s, c, sim.ts, true);
        s.thrust = thrust_after(sim, state.thrust, c[3], sim.ts);
        c
    };
    for i in (4..4 * CMD_BUF_LEN).rev() {
        s.cmd_hist[i] = s.cmd_hist[i - 4];
    }
    s.cmd_hist[..4].copy_from_slice(&cmd);
    s.step += 1;
    (s, [active[0], active[1], active[2]])
}
