//! Discrete-time LQR and steady-state Kalman gains from the discrete algebraic Riccati
//! equation, solved in code (no pasted numbers).

use anyhow::{bail, Result};
use nalgebra::DMatrix;

/// Solve `P = A'PA - A'PB (R + B'PB)^-1 B'PA + Q` by iterating the Riccati difference
/// equation from `P = Q` until it stops changing (relative 1e-13). Needs (A, B) stabilisable
/// and (A, Q^1/2) detectable; refuses to return a non-converged `P`.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let mut p = q.clone();
    for _ in 0..1_000_000 {
        let btp = b.transpose() * &p;
        let s = r + &btp * b;
        let Some(s_inv) = s.clone().try_inverse() else {
            bail!("Riccati iteration: R + B'PB is singular")
        };
        let next = a.transpose() * &p * a - a.transpose() * &p * b * s_inv * &btp * a + q;
        let diff = (&next - &p).abs().max();
        let scale = next.abs().max().max(1e-300);
        p = next;
        if !p.iter().all(|x| x.is_finite()) {
            bail!("Riccati iteration diverged: is (A, B) stabilisable?");
        }
        if diff <= 1e-13 * scale {
            return Ok(p);
        }
    }
    bail!("Riccati iteration did not converge in 1e6 iterations")
}

/// LQR gain `K = (R + B'PB)^-1 B'PA` for `u = -K x`.
pub fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let p = dare(a, b, q, r)?;
    let s = r + b.transpose() * &p * b;
    Ok(s.try_inverse().expect("checked in dare") * b.transpose() * &p * a)
}

/// Steady-state Kalman gain of the filtered ("current") estimator for
/// `x+ = A x + w`, `z = C x + v`, `w ~ N(0, W)`, `v ~ N(0, V)`:
/// `L = M C' (C M C' + V)^-1` with `M` the a-priori covariance from the dual DARE.
pub fn kalman_gain(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    w: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let m = dare(&a.transpose(), &c.transpose(), w, v)?;
    let s = c * &m * c.transpose() + v;
    let Some(s_inv) = s.try_inverse() else {
        bail!("Kalman gain: C M C' + V is singular")
    };
    Ok(&m * c.transpose() * s_inv)
}

/// Spectral radius of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    m.clone()
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_riccati_matches_the_closed_form() {
        // x+ = a x + b u: b^2 P^2 + (r (1 - a^2) - q b^2) P - q r = 0.
        let (a, b, q, r) = (1.2f64, 0.5f64, 2.0f64, 0.3f64);
        let m = |x: f64| DMatrix::from_element(1, 1, x);
        let p = dare(&m(a), &m(b), &m(q), &m(r)).unwrap()[(0, 0)];
        let lin = r * (1.0 - a * a) - q * b * b;
        let want = (-lin + (lin * lin + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
        assert!((p - want).abs() < 1e-9 * want, "{p} vs {want}");
        let k = lqr_gain(&m(a), &m(b), &m(q), &m(r)).unwrap()[(0, 0)];
        assert!((k - b * p * a / (r + b * b * p)).abs() < 1e-12);
        assert!((a - b * k).abs() < 1.0, "closed loop is stable");
    }

    #[test]
    fn scalar_kalman_gain_matches_the_closed_form() {
        // Random walk x+ = x + w observed as z = x + v: M solves M^2 - W M - W V = 0.
        let (w, v) = (0.04f64, 0.25f64);
        let m = |x: f64| DMatrix::from_element(1, 1, x);
        let l = kalman_gain(&m(1.0), &m(1.0), &m(w), &m(v)).unwrap()[(0, 0)];
        let mm = (w + (w * w + 4.0 * w * v).sqrt()) / 2.0;
        assert!((l - mm / (mm + v)).abs() < 1e-10);
    }

    #[test]
    fn double_integrator_lqr_solves_its_riccati_equation() {
        let t = 0.1;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t]);
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 0.1]));
        let r = DMatrix::from_element(1, 1, 0.01);
        let p = dare(&a, &b, &q, &r).unwrap();
        let btp = b.transpose() * &p;
        let resid = a.transpose() * &p * &a
            - a.transpose() * &p * &b * (&r + &btp * &b).try_inverse().unwrap() * &btp * &a
            + &q
            - &p;
        assert!(resid.abs().max() < 1e-9);
        let k = lqr_gain(&a, &b, &q, &r).unwrap();
        assert!(spectral_radius(&(&a - &b * k)) < 1.0);
    }
}
