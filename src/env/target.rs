//! Target trajectories: fixed point, the paper's per-axis sinusoid, ramps, and an optional
//! stop. Position, velocity and acceleration are analytic functions of time.

use super::params::family;
use super::state::EpisodeParams;
use crate::math::{add, Vec3};

/// Target position, velocity and acceleration in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetKinematics {
    /// p_r, m.
    pub p: Vec3,
    /// p_r', m/s.
    pub v: Vec3,
    /// p_r'', m/s^2.
    pub a: Vec3,
}

/// The target at time `t` (s since reset).
///
/// A stop freezes the trajectory's clock for `stop_duration` seconds from `stop_start`;
/// afterwards the path continues from where it stopped, so p_r stays continuous.
/// Sinusoid, per axis: `A sin(2 pi f tau + phi) - A sin(phi)` (paper section IV-A).
#[inline]
pub fn target_at(ep: &EpisodeParams, t: f32) -> TargetKinematics {
    let mut tau = t;
    let mut moving = 1.0f32;
    if ep.stop_duration > 0.0 && t >= ep.stop_start {
        if t < ep.stop_start + ep.stop_duration {
            tau = ep.stop_start;
            moving = 0.0;
        } else {
            tau = t - ep.stop_duration;
        }
    }
    let mut off = [0.0f32; 3];
    let mut v = [0.0f32; 3];
    let mut a = [0.0f32; 3];
    if ep.family == family::SINUSOID {
        for i in 0..3 {
            let omega = std::f32::consts::TAU * ep.frequency[i];
            let arg = omega * tau + ep.phase[i];
            let (s, c) = (arg.sin(), arg.cos());
            off[i] = ep.amplitude[i] * s - ep.amplitude[i] * ep.phase[i].sin();
            v[i] = moving * ep.amplitude[i] * omega * c;
            a[i] = -moving * ep.amplitude[i] * omega * omega * s;
        }
    } else if ep.family == family::RAMP {
        for i in 0..3 {
            off[i] = ep.ramp_velocity[i] * tau;
            v[i] = moving * ep.ramp_velocity[i];
        }
    }
    TargetKinematics {
        p: add(ep.target_p0, off),
        v,
        a,
    }
}
