//! Adam (Kingma and Ba 2015) with bias correction, over a flat parameter vector.

/// Adam moments and step count for one parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator guard.
    pub eps: f32,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    /// Fresh moments for `n` parameters (PyTorch defaults but the learning rate).
    pub fn new(n: usize, lr: f32) -> Self {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One step `params -= lr m_hat / (sqrt(v_hat) + eps)`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        assert_eq!(params.len(), self.m.len());
        assert_eq!(grad.len(), self.m.len());
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let step = self.lr / bc1;
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        for ((p, g), (m, v)) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            // Moments of parameters whose gradient stays zero (dead ReLUs) decay geometrically
            // into subnormal floats, which made this loop 10x slower after ~1e5 updates
            // (26% of a training profile): flush them to zero. Below 1e-30 they cannot move a
            // parameter (eps = 1e-8 bounds the step).
            let m_new = b1 * *m + (1.0 - b1) * g;
            let v_new = b2 * *v + (1.0 - b2) * g * g;
            *m = if m_new.abs() < 1e-30 { 0.0 } else { m_new };
            *v = if v_new < 1e-30 { 0.0 } else { v_new };
            *p -= step * *m / ((*v / bc2).sqrt() + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Adam;

    #[test]
    fn first_step_moves_each_parameter_by_the_learning_rate() {
        let mut a = Adam::new(3, 0.1);
        let mut p = [1.0f32, -2.0, 0.5];
        a.step(&mut p, &[0.3, -4.0, 0.0]);
        // Bias-corrected first step: -lr * sign(g) (up to eps), and nothing where g = 0.
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] + 1.9).abs() < 1e-6 && p[2] == 0.5);
    }

    #[test]
    fn moments_of_a_dead_parameter_flush_to_zero_instead_of_going_subnormal() {
        let mut a = Adam::new(1, 1e-3);
        let mut p = [0.0f32];
        a.step(&mut p, &[1e-3]);
        for _ in 0..200_000 {
            a.step(&mut p, &[0.0]);
        }
        assert!(
            a.m[0] == 0.0 && a.v[0] == 0.0,
            "m {:e}, v {:e}",
            a.m[0],
            a.v[0]
        );
        assert!(a.m[0].is_normal() || a.m[0] == 0.0);
    }
}
