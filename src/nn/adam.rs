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

    /// One step `params -= lr m_hat / (sqrt(v_hat) + eps)`, element by element: in chunks
    /// forked through [`crate::par::join`], the same result on any number of threads.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        assert_eq!(params.len(), self.m.len());
        assert_eq!(grad.len(), self.m.len());
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let k = Consts {
            b1: self.beta1,
            b2: self.beta2,
            eps: self.eps,
            step: self.lr / bc1,
            bc2: 1.0 - self.beta2.powi(self.t as i32),
        };
        chunks(&k, params, grad, &mut self.m, &mut self.v);
    }
}

/// [`update`] over chunks of [`CHUNK`], halves forked.
fn chunks(k: &Consts, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    match crate::par::split_point(p.len(), CHUNK) {
        None => update(k, p, g, m, v),
        Some(h) => {
            let ((p0, p1), (g0, g1)) = (p.split_at_mut(h), g.split_at(h));
            let ((m0, m1), (v0, v1)) = (m.split_at_mut(h), v.split_at_mut(h));
            crate::par::join(|| chunks(k, p0, g0, m0, v0), || chunks(k, p1, g1, m1, v1));
        }
    }
}

/// Parameters per task of [`Adam::step`].
const CHUNK: usize = crate::par::ELEMENTS_PER_TASK;

/// What every element's update reads.
struct Consts {
    b1: f32,
    b2: f32,
    eps: f32,
    /// lr / (1 - beta1^t).
    step: f32,
    /// 1 - beta2^t.
    bc2: f32,
}

/// The update of one chunk, with the widest vectors the CPU has (the same IEEE operations,
/// so the same result: Rust never fuses a multiply and an add by itself).
fn update(k: &Consts, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { update_avx2(k, p, g, m, v) };
    }
    update_scalar(k, p, g, m, v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn update_avx2(k: &Consts, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    update_scalar(k, p, g, m, v)
}

#[inline(always)]
fn update_scalar(k: &Consts, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    for ((p, g), (m, v)) in p.iter_mut().zip(g).zip(m.iter_mut().zip(v.iter_mut())) {
        // Moments of parameters whose gradient stays zero (dead ReLUs) decay geometrically
        // into subnormal floats, which made this loop 10x slower after ~1e5 updates
        // (26% of a training profile): flush them to zero. Below 1e-30 they cannot move a
        // parameter (eps = 1e-8 bounds the step).
        let m_new = k.b1 * *m + (1.0 - k.b1) * g;
        let v_new = k.b2 * *v + (1.0 - k.b2) * g * g;
        *m = if m_new.abs() < 1e-30 { 0.0 } else { m_new };
        *v = if v_new < 1e-30 { 0.0 } else { v_new };
        *p -= k.step * *m / ((*v / k.bc2).sqrt() + k.eps);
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

    /// A vector of several chunks on two threads gets, element for element, the step a
    /// one-element optimiser computes: chunking and vector width change nothing.
    #[test]
    fn a_long_vector_on_two_threads_steps_as_each_element_alone() {
        let n = 3 * super::CHUNK + 17;
        let grads: Vec<Vec<f32>> = (0..3)
            .map(|s| {
                (0..n)
                    .map(|i| ((i * 7 + s * 13) as f32 * 0.37).sin())
                    .collect()
            })
            .collect();
        let p0: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (mut a, mut p) = (Adam::new(n, 1e-3), p0.clone());
        pool.install(|| grads.iter().for_each(|g| a.step(&mut p, g)));
        for i in [
            0,
            1,
            super::CHUNK - 1,
            super::CHUNK,
            2 * super::CHUNK + 5,
            n - 1,
        ] {
            let (mut one, mut q) = (Adam::new(1, 1e-3), [p0[i]]);
            grads.iter().for_each(|g| one.step(&mut q, &[g[i]]));
            assert_eq!(
                (p[i], a.m[i], a.v[i]),
                (q[0], one.m[0], one.v[0]),
                "element {i}"
            );
        }
    }
}
