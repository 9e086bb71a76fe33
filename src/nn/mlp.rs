//! A multi-layer perceptron with ReLU hidden layers and a linear output, forward and backward
//! by hand over flat row-major buffers.
//!
//! Parameters are one flat vector, layer by layer: `W_l` as `[in, out]` row-major, then `b_l`
//! (`[out]`), so `z = h W + b`. The same layout will be mirrored by a WGSL learner.
//!
//! With [`Mlp::layer_norm`] each hidden layer normalises its pre-activation per row before the
//! ReLU, `h = relu((z - mean z) / sqrt(var z + eps))` (Ba et al. 2016, without gain or bias,
//! so the parameter layout is the same).

use super::linalg::matmul;

/// The parameters and layer sizes of an MLP.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// Layer widths, input first: `[in, hidden.., out]`.
    pub sizes: Vec<usize>,
    /// All weights and biases, see the module doc for the layout.
    pub params: Vec<f32>,
    /// Hidden pre-activations normalised per row before the ReLU (no parameters).
    pub layer_norm: bool,
}

/// The variance floor of the layer normalisation (PyTorch's and dfdx's default).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Buffers of one forward pass, kept for the backward pass (reused across calls).
#[derive(Clone, Debug, Default)]
pub struct Activations {
    /// Batch size of the last forward pass.
    pub batch: usize,
    /// `h[l]`: input of layer `l` (`h[0]` is the network input, later ones post-ReLU).
    pub h: Vec<Vec<f32>>,
    /// Network output `[batch, out]`.
    pub out: Vec<f32>,
    /// With layer normalisation: `y[l]`, the normalised pre-activation of hidden layer `l`
    /// (`[batch, out]`), and `inv_std[l]`, its rows' 1 / sqrt(var + eps).
    y: Vec<Vec<f32>>,
    inv_std: Vec<Vec<f32>>,
    d_a: Vec<f32>,
    d_b: Vec<f32>,
}

impl Mlp {
    /// PyTorch's default initialisation: every weight and bias ~ U(-1/sqrt(in), 1/sqrt(in)).
    pub fn new(sizes: &[usize], uniform: &mut impl FnMut() -> f32) -> Self {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&s| s > 0),
            "an MLP needs at least 2 non-zero layer sizes"
        );
        let mut params = Vec::new();
        for l in 0..sizes.len() - 1 {
            let bound = 1.0 / (sizes[l] as f32).sqrt();
            for _ in 0..sizes[l] * sizes[l + 1] + sizes[l + 1] {
                params.push(bound * (2.0 * uniform() - 1.0));
            }
        }
        Mlp {
            sizes: sizes.to_vec(),
            params,
            layer_norm: false,
        }
    }

    /// The same network with its hidden layers normalised (`on`) or not.
    pub fn with_layer_norm(mut self, on: bool) -> Self {
        self.layer_norm = on;
        self
    }

    /// Number of linear layers.
    pub fn num_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Offsets of `W_l` and `b_l` in [`Mlp::params`].
    pub fn layer_offsets(&self, l: usize) -> (usize, usize) {
        let mut off = 0;
        for j in 0..l {
            off += self.sizes[j] * self.sizes[j + 1] + self.sizes[j + 1];
        }
        (off, off + self.sizes[l] * self.sizes[l + 1])
    }

    /// Forward pass of `x` (`[batch, in]`); the output is `ws.out` (`[batch, out]`).
    pub fn forward<'a>(&self, x: &[f32], batch: usize, ws: &'a mut Activations) -> &'a [f32] {
        assert_eq!(
            x.len(),
            batch * self.input_dim(),
            "Mlp::forward: input is not batch x in"
        );
        let layers = self.num_layers();
        ws.batch = batch;
        ws.h.resize(layers, Vec::new());
        if self.layer_norm {
            ws.y.resize(layers - 1, Vec::new());
            ws.inv_std.resize(layers - 1, Vec::new());
        }
        ws.h[0].clear();
        ws.h[0].extend_from_slice(x);
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.layer_offsets(l);
            let mut z = std::mem::take(if l + 1 < layers {
                &mut ws.h[l + 1]
            } else {
                &mut ws.out
            });
            z.resize(batch * n_out, 0.0);
            for row in z.chunks_exact_mut(n_out) {
                row.copy_from_slice(&self.params[b..b + n_out]);
            }
            matmul(
                &mut z,
                &ws.h[l],
                &self.params[w..w + n_in * n_out],
                batch,
                n_out,
                n_in,
                false,
                false,
                true,
            );
            if l + 1 < layers {
                if self.layer_norm {
                    normalise_rows(&mut z, n_out, &mut ws.y[l], &mut ws.inv_std[l]);
                }
                z.iter_mut().for_each(|v| *v = v.max(0.0));
                ws.h[l + 1] = z;
            } else {
                ws.out = z;
            }
        }
        &ws.out
    }

    /// Backward pass from `d_out = dL/d(out)` (`[batch, out]`) of the last forward pass in `ws`.
    /// Writes `dL/d(params)` into `grad` (overwriting) and `dL/d(x)` into `d_input` when given.
    pub fn backward(
        &self,
        ws: &mut Activations,
        d_out: &[f32],
        mut grad: Option<&mut [f32]>,
        d_input: Option<&mut [f32]>,
    ) {
        let batch = ws.batch;
        assert_eq!(
            d_out.len(),
            batch * self.output_dim(),
            "Mlp::backward: d_out is not batch x out"
        );
        let layers = self.num_layers();
        let mut d = std::mem::take(&mut ws.d_a);
        let mut d_prev = std::mem::take(&mut ws.d_b);
        d.clear();
        d.extend_from_slice(d_out);
        let want_input = d_input.is_some();
        for l in (0..layers).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = self.layer_offsets(l);
            if let Some(g) = grad.as_deref_mut() {
                // dW = h^T d, db = column sums of d.
                matmul(
                    &mut g[w..w + n_in * n_out],
                    &ws.h[l],
                    &d,
                    n_in,
                    n_out,
                    batch,
                    true,
                    false,
                    false,
                );
                let gb = &mut g[b..b + n_out];
                gb.fill(0.0);
                for row in d.chunks_exact(n_out) {
                    for (s, v) in gb.iter_mut().zip(row) {
                        *s += *v;
                    }
                }
            }
            if l > 0 || want_input {
                // dh = d W^T, then through the ReLU that produced h (l > 0).
                d_prev.resize(batch * n_in, 0.0);
                matmul(
                    &mut d_prev,
                    &d,
                    &self.params[w..w + n_in * n_out],
                    batch,
                    n_in,
                    n_out,
                    false,
                    true,
                    false,
                );
                if l > 0 {
                    // Branch-free so it vectorises.
                    for (g, &h) in d_prev.iter_mut().zip(&ws.h[l]) {
                        *g = if h > 0.0 { *g } else { 0.0 };
                    }
                    if self.layer_norm {
                        normalise_rows_backward(
                            &mut d_prev,
                            n_in,
                            &ws.y[l - 1],
                            &ws.inv_std[l - 1],
                        );
                    }
                }
                std::mem::swap(&mut d, &mut d_prev);
            }
        }
        if let Some(di) = d_input {
            di.copy_from_slice(&d);
        }
        ws.d_a = d;
        ws.d_b = d_prev;
    }

    /// Polyak averaging `self <- tau src + (1 - tau) self` (target networks).
    pub fn polyak_from(&mut self, src: &Mlp, tau: f32) {
        assert_eq!(self.sizes, src.sizes);
        polyak(&mut self.params, &src.params, tau);
    }

    /// One network whose output is the mean of `members`' outputs, for any input: the members
    /// side by side. The first layer's columns and every hidden layer's blocks are the
    /// members' (zero between members, so their hidden units never mix), and the output layer
    /// is the members' divided by their number, `y = (1/K) sum_k y_k`. The members must have
    /// one shape and be without layer normalisation (a normalised row would mix them); the
    /// result is `K` times as wide in every hidden layer.
    pub fn mean_of(members: &[Mlp]) -> Result<Mlp, String> {
        let first = members
            .first()
            .ok_or("an ensemble needs at least one member")?;
        for (k, m) in members.iter().enumerate() {
            if m.sizes != first.sizes {
                return Err(format!(
                    "member {k} has layer sizes {:?}, member 0 {:?}: an ensemble's members share one shape",
                    m.sizes, first.sizes
                ));
            }
            if m.layer_norm {
                return Err(format!(
                    "member {k} normalises its hidden layers: only plain MLPs can be placed side by side"
                ));
            }
        }
        let k_n = members.len();
        let last = first.num_layers() - 1;
        let width = |l: usize| {
            if l == 0 || l == first.num_layers() {
                first.sizes[l]
            } else {
                k_n * first.sizes[l]
            }
        };
        let sizes: Vec<usize> = (0..=first.num_layers()).map(width).collect();
        let mut params = Vec::new();
        for l in 0..first.num_layers() {
            let (n_in, n_out) = (first.sizes[l], first.sizes[l + 1]);
            let (w_in, w_out) = (width(l), width(l + 1));
            let mut w = vec![0.0f32; w_in * w_out];
            let mut b = vec![0.0f32; w_out];
            for (k, m) in members.iter().enumerate() {
                let (w_off, b_off) = m.layer_offsets(l);
                let mw = &m.params[w_off..w_off + n_in * n_out];
                let mb = &m.params[b_off..b_off + n_out];
                // Where member k's block sits: its own rows (inputs) unless the layer reads
                // the shared input, its own columns (outputs) unless it writes the shared output.
                let row0 = if l == 0 { 0 } else { k * n_in };
                let col0 = if l == last { 0 } else { k * n_out };
                let scale = if l == last { 1.0 / k_n as f32 } else { 1.0 };
                for i in 0..n_in {
                    for j in 0..n_out {
                        w[(row0 + i) * w_out + col0 + j] += scale * mw[i * n_out + j];
                    }
                }
                for j in 0..n_out {
                    b[col0 + j] += scale * mb[j];
                }
            }
            params.extend(w);
            params.extend(b);
        }
        Ok(Mlp {
            sizes,
            params,
            layer_norm: false,
        })
    }
}

/// Each `n`-wide row of `z` to `(z - mean) / sqrt(var + eps)` (biased variance), keeping the
/// result in `y` and each row's `1 / sqrt(var + eps)` in `inv_std` for the backward pass.
fn normalise_rows(z: &mut [f32], n: usize, y: &mut Vec<f32>, inv_std: &mut Vec<f32>) {
    inv_std.clear();
    for row in z.chunks_exact_mut(n) {
        let mean = dot_lanes(row, None) / n as f32;
        row.iter_mut().for_each(|v| *v -= mean);
        let var = dot_lanes(row, Some(row)) / n as f32;
        let s = 1.0 / (var + LAYER_NORM_EPS).sqrt();
        row.iter_mut().for_each(|v| *v *= s);
        inv_std.push(s);
    }
    y.clear();
    y.extend_from_slice(z);
}

/// The gradient `g = dL/dy` of each row, in place, to `dL/dz` through [`normalise_rows`]:
/// `dz = s (g - mean g - y mean(g y))`.
fn normalise_rows_backward(g: &mut [f32], n: usize, y: &[f32], inv_std: &[f32]) {
    for ((g, y), &s) in g.chunks_exact_mut(n).zip(y.chunks_exact(n)).zip(inv_std) {
        let mean_g = dot_lanes(g, None) / n as f32;
        let mean_gy = dot_lanes(g, Some(y)) / n as f32;
        g.iter_mut()
            .zip(y)
            .for_each(|(g, y)| *g = s * (*g - mean_g - y * mean_gy));
    }
}

/// `sum_i a_i b_i` (`b` = ones when `None`) over 8 partial sums, so it vectorises; the same
/// order on every call.
fn dot_lanes(a: &[f32], b: Option<&[f32]>) -> f32 {
    let mut acc = [0.0f32; 8];
    let (head, tail) = a.split_at(a.len() / 8 * 8);
    let mut rest = match b {
        Some(b) => {
            let (bh, bt) = b.split_at(head.len());
            for (x, y) in head.chunks_exact(8).zip(bh.chunks_exact(8)) {
                for k in 0..8 {
                    acc[k] += x[k] * y[k];
                }
            }
            tail.iter().zip(bt).map(|(x, y)| x * y).sum::<f32>()
        }
        None => {
            for x in head.chunks_exact(8) {
                for k in 0..8 {
                    acc[k] += x[k];
                }
            }
            tail.iter().sum::<f32>()
        }
    };
    rest += acc.iter().sum::<f32>();
    rest
}

/// `t <- t + tau (s - t)` element by element, in chunks with halves forked through
/// [`crate::par::join`]: the same on any thread count.
fn polyak(t: &mut [f32], s: &[f32], tau: f32) {
    match crate::par::split_point(t.len(), crate::par::ELEMENTS_PER_TASK) {
        None => t.iter_mut().zip(s).for_each(|(t, s)| *t += tau * (s - *t)),
        Some(h) => {
            let ((t0, t1), (s0, s1)) = (t.split_at_mut(h), s.split_at(h));
            crate::par::join(|| polyak(t0, s0, tau), || polyak(t1, s1, tau));
        }
    }
}
