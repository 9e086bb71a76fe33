//! Small `f32` vector and quaternion helpers for the environment kernel.
//!
//! They are written operation by operation like the functions of the same names in
//! `shaders/`, so the CPU reference and the WGSL kernel can be read side by side and round
//! alike. Quaternions are `[w, x, y, z]`, unit, and rotate body vectors into the world frame:
//! `R(q) v_body = v_world`.

/// A 3-vector.
pub type Vec3 = [f32; 3];
/// A unit quaternion `[w, x, y, z]`.
pub type Quat = [f32; 4];

/// The identity rotation.
pub const QUAT_IDENTITY: Quat = [1.0, 0.0, 0.0, 0.0];

/// `a + b`.
#[inline]
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
#[inline]
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s a`.
#[inline]
pub fn scale(a: Vec3, s: f32) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// `a . b`.
#[inline]
pub fn dot(a: Vec3, b: Vec3) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a x b`.
#[inline]
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Euclidean norm.
#[inline]
pub fn norm(a: Vec3) -> f32 {
    dot(a, a).sqrt()
}

/// Hamilton product `a b`.
#[inline]
pub fn quat_mul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `q / |q|`.
#[inline]
pub fn quat_normalize(q: Quat) -> Quat {
    let inv = 1.0 / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv]
}

/// The rotation a constant body rate `w` (rad/s) produces in `dt` seconds:
/// `exp(dt [w]x)` as a quaternion, so that `q(t + dt) = q(t) * quat_exp_rate(w, dt)`.
#[inline]
pub fn quat_exp_rate(w: Vec3, dt: f32) -> Quat {
    let rate = norm(w);
    let half = 0.5 * rate * dt;
    // sin(half) / rate, with its Taylor series near zero rate.
    let (c, s) = if half < 1e-4 {
        (
            1.0 - 0.5 * half * half,
            0.5 * dt * (1.0 - half * half / 6.0),
        )
    } else {
        (half.cos(), half.sin() / rate)
    };
    [c, w[0] * s, w[1] * s, w[2] * s]
}

/// Rotation about the world z axis by `yaw` radians.
#[inline]
pub fn quat_from_yaw(yaw: f32) -> Quat {
    let h = 0.5 * yaw;
    [h.cos(), 0.0, 0.0, h.sin()]
}

/// `R(q) v`: a body-frame vector in the world frame.
#[inline]
pub fn rotate(q: Quat, v: Vec3) -> Vec3 {
    let u = [q[1], q[2], q[3]];
    let t = scale(cross(u, v), 2.0);
    add(add(v, scale(t, q[0])), cross(u, t))
}

/// `R(q)^T v`: a world-frame vector in the body frame.
#[inline]
pub fn rotate_inv(q: Quat, v: Vec3) -> Vec3 {
    rotate([q[0], -q[1], -q[2], -q[3]], v)
}

/// The third column of `R(q)`: the body z (thrust) axis in the world frame.
#[inline]
pub fn body_z(q: Quat) -> Vec3 {
    [
        2.0 * (q[1] * q[3] + q[0] * q[2]),
        2.0 * (q[2] * q[3] - q[0] * q[1]),
        1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]),
    ]
}

/// `R(q)` as a row-major 3x3 matrix.
pub fn quat_to_matrix(q: Quat) -> [[f32; 3]; 3] {
    let c0 = rotate(q, [1.0, 0.0, 0.0]);
    let c1 = rotate(q, [0.0, 1.0, 0.0]);
    let c2 = rotate(q, [0.0, 0.0, 1.0]);
    [
        [c0[0], c1[0], c2[0]],
        [c0[1], c1[1], c2[1]],
        [c0[2], c1[2], c2[2]],
    ]
}

/// The unit quaternion of a rotation matrix (row-major), by Shepperd's method.
/// Returns `None` when the matrix is not a rotation to within `1e-3`.
pub fn matrix_to_quat(m: [[f64; 3]; 3]) -> Option<Quat> {
    for i in 0..3 {
        for j in 0..3 {
            let rtr: f64 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if !(rtr - want).abs().le(&1e-3) {
                return None;
            }
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if (det - 1.0).abs() > 1e-3 {
        return None;
    }
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (m[2][1] - m[1][2]) / s,
            (m[0][2] - m[2][0]) / s,
            (m[1][0] - m[0][1]) / s,
        ]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [
            (m[2][1] - m[1][2]) / s,
            0.25 * s,
            (m[0][1] + m[1][0]) / s,
            (m[0][2] + m[2][0]) / s,
        ]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [
            (m[0][2] - m[2][0]) / s,
            (m[0][1] + m[1][0]) / s,
            0.25 * s,
            (m[1][2] + m[2][1]) / s,
        ]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [
            (m[1][0] - m[0][1]) / s,
            (m[0][2] + m[2][0]) / s,
            (m[1][2] + m[2][1]) / s,
            0.25 * s,
        ]
    };
    Some(quat_normalize([
        q[0] as f32,
        q[1] as f32,
        q[2] as f32,
        q[3] as f32,
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotate_inverse_round_trips() {
        let q = quat_normalize([0.3, -0.5, 0.7, 0.1]);
        let v = [1.0, -2.0, 0.5];
        let back = rotate_inv(q, rotate(q, v));
        for i in 0..3 {
            assert!((back[i] - v[i]).abs() < 1e-5);
        }
        let z = body_z(q);
        let z2 = rotate(q, [0.0, 0.0, 1.0]);
        for i in 0..3 {
            assert!((z[i] - z2[i]).abs() < 1e-6);
        }
    }

    #[test]
    fn matrix_quat_round_trip() {
        let q = quat_normalize([0.3, -0.5, 0.7, 0.1]);
        let m = quat_to_matrix(q).map(|r| r.map(f64::from));
        let q2 = matrix_to_quat(m).unwrap();
        let sign = if q2[0] * q[0] < 0.0 { -1.0 } else { 1.0 };
        for i in 0..4 {
            assert!((q2[i] * sign - q[i]).abs() < 1e-5);
        }
        assert!(matrix_to_quat([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).is_none());
    }
}
