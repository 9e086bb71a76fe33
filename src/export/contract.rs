//! What a vehicle must feed a policy each step and what it gets back: the observation and
//! action vectors entry by entry (name, unit, meaning), read from the policy file. The C
//! export's comment block, the CSV columns of `mavtrack act` and docs/DEPLOY.md all come from
//! here, so they cannot disagree.

use crate::sac::policy::{Policy, ACTION_LAYOUT_RELATIVE_ABOVE_HOVER};
use crate::sac::squash::ACT;

/// One entry of the observation or action vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Column name (`mavtrack act`'s CSV header).
    pub name: String,
    /// Unit.
    pub unit: &'static str,
    /// What the vehicle computes for it.
    pub meaning: String,
}

/// Action channel names, in order.
pub const ACTION_NAMES: [&str; ACT] = ["u_wx", "u_wy", "u_wz", "u_lambda"];

/// The measurement noise std the policy was trained with, m, from its recorded config.
fn trained_noise_std(policy: &Policy) -> Option<f64> {
    let config: toml::Value = toml::from_str(policy.meta.provenance.get("config")?).ok()?;
    config.get("task")?.get("noise_std")?.as_float()
}

/// The observation vector, entry by entry, oldest error first.
pub fn observation(policy: &Policy) -> Vec<Entry> {
    let m = &policy.meta;
    let h = m.history_len as usize;
    let mut out = Vec::with_capacity(policy.actor.input_dim());
    for i in 0..h {
        let lag = h - 1 - i;
        let step = if lag == 0 {
            "k".to_string()
        } else {
            format!("k-{lag}")
        };
        for (j, axis) in ["x", "y", "z"].iter().enumerate() {
            out.push(Entry {
                name: format!("e_{axis}[{step}]"),
                unit: "m",
                meaning: format!(
                    "measured error y_r - y, {axis} (y_r = {:.3} m), at step {step}",
                    m.set_point[j]
                ),
            });
        }
    }
    if policy.observes_attitude() {
        for axis in ["x", "y", "z"] {
            out.push(Entry {
                name: format!("up_{axis}"),
                unit: "1",
                meaning: format!(
                    "the world's up axis in the body frame, R^T e3, {axis} (level: [0, 0, 1]), from the attitude estimate"
                ),
            });
        }
    }
    if policy.observes_filter() {
        for (name, unit, what) in [
            (
                "v_rel",
                "m/s",
                "relative velocity R^T (v - v_target) = -R^T d'",
            ),
            (
                "a_rel",
                "m/s^2",
                "relative acceleration R^T (a - a_target) = R^T (a_nom - b)",
            ),
        ] {
            for axis in ["x", "y", "z"] {
                out.push(Entry {
                    name: format!("{name}_{axis}"),
                    unit,
                    meaning: format!("{what}, {axis}, body frame, from the filter's estimate"),
                });
            }
        }
    }
    if policy.observes_command() {
        let thrust = if policy.observes_thrust_washout() {
            format!(
                "(f - f_lp) / (m0 g): the thrust f minus its low-pass f_lp, over m0 g = {} N",
                m.nominal_hover_thrust
            )
        } else {
            format!("f / (m0 g) - 1, m0 g = {} N", m.nominal_hover_thrust)
        };
        out.push(Entry {
            name: "thrust".into(),
            unit: "1",
            meaning: thrust,
        });
        for (axis, name) in ["x", "y", "z"].iter().zip(&ACTION_NAMES) {
            out.push(Entry {
                name: format!("{name}[k-1]"),
                unit: "1",
                meaning: format!(
                    "body-rate command w_{axis} sent last step / {} rad/s",
                    m.max_body_rate
                ),
            });
        }
        out.push(Entry {
            name: "u_lambda[k-1]".into(),
            unit: "1",
            meaning: format!(
                "thrust-rate command sent last step, N/s, / {} N/s",
                m.max_thrust_rate
            ),
        });
    }
    out
}

/// The action vector: the normalised command, saturated to [-1, 1].
pub fn action(policy: &Policy) -> Vec<Entry> {
    let m = &policy.meta;
    let lambda = if m.action_layout == ACTION_LAYOUT_RELATIVE_ABOVE_HOVER {
        format!(
            "thrust rate = u_lambda * {} N/s * max(f / {} N, 1), saturated at {} N/s",
            m.max_thrust_rate, m.nominal_hover_thrust, m.max_thrust_rate
        )
    } else {
        format!("thrust rate = u_lambda * {} N/s", m.max_thrust_rate)
    };
    let mut out: Vec<Entry> = ["x", "y", "z"]
        .iter()
        .zip(ACTION_NAMES)
        .map(|(axis, name)| Entry {
            name: name.into(),
            unit: "1",
            meaning: format!(
                "body rate w_{axis} = {name} * {} rad/s (body frame)",
                m.max_body_rate
            ),
        })
        .collect();
    out.push(Entry {
        name: ACTION_NAMES[3].into(),
        unit: "1",
        meaning: lambda,
    });
    out
}

/// How the vehicle runs the relative-position filter whose estimates the policy reads
/// (`env::filter`): per world axis, in the order of one step.
fn filter_lines(policy: &Policy) -> Vec<String> {
    let m = &policy.meta;
    let [l_d, l_v, l_b] = m.filter_gain;
    let [q_j, r_w, p_v, p_b] = m.filter_covariance;
    let gains = if p_v > 0.0 {
        "the time-varying gains L below".to_string()
    } else {
        format!("L = [{l_d}, {l_v}, {l_b}], the steady-state gains")
    };
    let mut lines = vec![
        format!(
            "Filter, per world axis i, state [d, d', b] (d = p_target - p, world frame, m): every step, with the new measurement e (unclipped) and z = R (y_r - e), the measured d, and a_nom = {g} (f / {hover} N) R e3 - {g} e3 (m/s^2, the own acceleration at the nominal mass; f the commanded thrust, N):",
            g = m.gravity,
            hover = m.nominal_hover_thrust
        ),
        format!(
            "  d- = d + t d' + t^2 (b / 2 - a_last / 3 - a_nom / 6); d'- = d' + t (b - (a_last + a_nom) / 2); then with n = z - d- and {gains}: d = d- + L_d n; d' = d'- + L_v n; b = b + L_b n; a_last = a_nom (t = {} s).",
            m.sampling_time
        ),
        "  At the first step: d = z, d' = 0, b = 0, a_last = a_nom. The policy reads -R^T d' and R^T (a_last - b). The C export's mavtrack_policy_filter runs this filter.".to_string(),
    ];
    if p_v > 0.0 {
        lines.push(format!(
            "  Gains: the covariance P of [d, d', b] (the same for every axis) is diag({r_w}, {p_v}, {p_b}) at the first step; then each step P- = A P A' + {q_j} g g' (A the triple integrator over t, g = [t^3 / 6, t^2 / 2, t]), L = P-[:, 0] / (P-[0, 0] + {r_w}), P = P- - L P-[0, :]."
        ));
    }
    lines
}

/// The contract as plain text lines: how the vector is made, then one line per entry.
pub fn describe(policy: &Policy) -> Vec<String> {
    let m = &policy.meta;
    let noise = trained_noise_std(policy).map_or("not recorded".to_string(), |s| format!("{s} m"));
    let washout = if m.thrust_washout_gain > 0.0 {
        let tau = -f64::from(m.sampling_time) / (1.0 - f64::from(m.thrust_washout_gain)).ln();
        format!(
            "f is the commanded collective thrust, N (the integral of the thrust-rate commands sent); f_lp its low-pass: f_lp = f at the first step, then at each step, before the observation, f_lp += {} (f - f_lp) (time constant {tau:.3} s). At the first step the last command is 0.",
            m.thrust_washout_gain
        )
    } else {
        String::new()
    };
    let mut lines = vec![
        format!(
            "Call once every {} s (the sampling time t_s the policy was trained at).",
            m.sampling_time
        ),
        format!(
            "Observation: {} floats. y = R^T (p_target - p) is the target's position in the body frame (x forward, z along the thrust), m; the history holds the last {} measurements of e = y_r - y, oldest first, 3 per step; the policy was trained with measurement noise std {noise} per axis. At the first step every slot holds the first measurement.",
            policy.actor.input_dim(),
            m.history_len
        ),
    ];
    if m.error_clip > 0.0 {
        lines.push(format!(
            "Each measurement longer than {} m is scaled down to that norm, its direction kept, before it enters the history.",
            m.error_clip
        ));
    }
    if !washout.is_empty() {
        lines.push(washout);
    }
    if policy.observes_filter() {
        lines.extend(filter_lines(policy));
    }
    for (i, e) in observation(policy).iter().enumerate() {
        lines.push(format!(
            "  obs[{i:>3}] {:<14} [{}] {}",
            e.name, e.unit, e.meaning
        ));
    }
    lines.push(format!(
        "Action: {ACT} floats in [-1, 1] (policy file: action = clamp(scale tanh(mu) - trim, -1, 1), scale {:?}, trim {:?}); the vehicle commands:",
        m.action_scale, m.action_trim
    ));
    for (i, e) in action(policy).iter().enumerate() {
        lines.push(format!(
            "  act[{i}] {:<8} [{}] {}",
            e.name, e.unit, e.meaning
        ));
    }
    lines
}
