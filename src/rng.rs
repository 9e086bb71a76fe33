//! Counter-based random numbers: no hidden generator state, every draw is a pure function of
//! its key.
//!
//! A draw is keyed by `(seed, env, episode, step)` and a `(stream, block)` counter, and hashed
//! with `pcg4d` (Jarzynski and Olano, "Hash Functions for GPU Rendering", JCGT 2020): 32-bit
//! integer multiply, add, xor and shift only, so the WGSL kernel computes the same bits.
//!
//! ```text
//! bits = pcg4d(pcg4d([seed, env, episode, step]) ^ [stream, block, C0, C1])   // 4 x u32
//! ```
//! Uniforms are `(bits >> 8) * 2^-24`, exact in `f32` on both sides; normals come from
//! Box-Muller on two uniforms (transcendentals: equal to within a few ulps, not bit for bit).

/// The four words of a draw's key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RngKey {
    /// Run seed.
    pub seed: u32,
    /// Environment index in the batch.
    pub env: u32,
    /// Episode counter of that environment.
    pub episode: u32,
    /// Step within the episode (0 for reset draws).
    pub step: u32,
}

/// What a draw is for; each purpose has its own stream so adding a draw never shifts another.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Stream {
    /// Tracker start position and yaw.
    TrackerInit = 0,
    /// Domain randomisation: alpha, delay, trajectory family, stop decision (block 0); the far
    /// spawn decision (block 1).
    Domain = 1,
    /// Target stop start time.
    TargetStop = 2,
    /// Target trajectory shape (blocks 0..=3).
    TargetShape = 3,
    /// Target spawn noise `w_s` (block = attempt).
    Spawn = 4,
    /// Measurement noise `w` of the actor observation.
    ObsNoise = 5,
}

/// First key constant of the hash (shared with WGSL as `RNG_C0`).
pub const C0: u32 = 0xA511_E9B3;
/// Second key constant of the hash (shared with WGSL as `RNG_C1`).
pub const C1: u32 = 0x63D8_3595;
/// Mixed into a learner generator's stream word (shared with WGSL as `RNG_STREAM_SALT`).
pub const STREAM_SALT: u32 = 0x5EED_0000;

/// The `pcg4d` hash.
#[inline]
pub fn pcg4d(v: [u32; 4]) -> [u32; 4] {
    let mut v = v.map(|x| x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223));
    v[0] = v[0].wrapping_add(v[1].wrapping_mul(v[3]));
    v[1] = v[1].wrapping_add(v[2].wrapping_mul(v[0]));
    v[2] = v[2].wrapping_add(v[0].wrapping_mul(v[1]));
    v[3] = v[3].wrapping_add(v[1].wrapping_mul(v[2]));
    v = v.map(|x| x ^ (x >> 16));
    v[0] = v[0].wrapping_add(v[1].wrapping_mul(v[3]));
    v[1] = v[1].wrapping_add(v[2].wrapping_mul(v[0]));
    v[2] = v[2].wrapping_add(v[0].wrapping_mul(v[1]));
    v[3] = v[3].wrapping_add(v[1].wrapping_mul(v[2]));
    v
}

/// Four random words for `key` in `stream`, block `block`.
#[inline]
pub fn draw_bits(key: RngKey, stream: Stream, block: u32) -> [u32; 4] {
    let k = pcg4d([key.seed, key.env, key.episode, key.step]);
    pcg4d([k[0] ^ stream as u32, k[1] ^ block, k[2] ^ C0, k[3] ^ C1])
}

/// A uniform in `[0, 1)` from the top 24 bits of `x`.
#[inline]
pub fn unit_uniform(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Four uniforms in `[0, 1)`.
#[inline]
pub fn uniforms(key: RngKey, stream: Stream, block: u32) -> [f32; 4] {
    draw_bits(key, stream, block).map(unit_uniform)
}

/// Four standard normals (two Box-Muller pairs).
#[inline]
pub fn normals(key: RngKey, stream: Stream, block: u32) -> [f32; 4] {
    let b = draw_bits(key, stream, block);
    let (z0, z1) = box_muller(b[0], b[1]);
    let (z2, z3) = box_muller(b[2], b[3]);
    [z0, z1, z2, z3]
}

#[inline]
fn box_muller(a: u32, b: u32) -> (f32, f32) {
    // u1 in (0, 1] so the log is finite.
    let u1 = ((a >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
    let u2 = unit_uniform(b);
    let r = (-2.0 * u1.ln()).sqrt();
    let theta = std::f32::consts::TAU * u2;
    (r * theta.cos(), r * theta.sin())
}

/// `lo + (hi - lo) u`.
#[inline]
pub fn lerp(lo: f32, hi: f32, u: f32) -> f32 {
    lo + (hi - lo) * u
}

/// Blocks of four normals per task of [`CounterRng::fill_normal`].
const NORMAL_BLOCKS_PER_TASK: usize = 256;

/// A counter-based generator for the learner (actions, replay sampling, initialisation): its
/// whole state is `(seed, stream, counter)`, so checkpoints store three integers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CounterRng {
    /// Run seed.
    pub seed: u32,
    /// Which consumer this generator serves (keeps consumers independent).
    pub stream: u32,
    /// Blocks drawn so far.
    pub counter: u64,
}

impl CounterRng {
    /// A generator at counter 0.
    pub fn new(seed: u32, stream: u32) -> Self {
        CounterRng {
            seed,
            stream,
            counter: 0,
        }
    }

    /// The next four random words.
    #[inline]
    pub fn next_bits(&mut self) -> [u32; 4] {
        let c = self.counter;
        self.counter += 1;
        let k = pcg4d([
            self.seed,
            self.stream ^ STREAM_SALT,
            (c >> 32) as u32,
            c as u32,
        ]);
        pcg4d([k[0] ^ C0, k[1], k[2] ^ C1, k[3]])
    }

    /// Fill `out` with uniforms in `[0, 1)`.
    pub fn fill_uniform(&mut self, out: &mut [f32]) {
        for chunk in out.chunks_mut(4) {
            let b = self.next_bits();
            chunk
                .iter_mut()
                .zip(b)
                .for_each(|(o, x)| *o = unit_uniform(x));
        }
    }

    /// Fill `out` with standard normals.
    pub fn fill_normal(&mut self, out: &mut [f32]) {
        // Block i of the fill is counter + i whoever computes it: long fills are split in
        // halves forked through `par::join`, the same draws on any thread count.
        match crate::par::split_point(out.len(), 4 * NORMAL_BLOCKS_PER_TASK) {
            None => self.fill_normal_here(out),
            Some(h) => {
                let (a, b) = out.split_at_mut(h);
                let mut second = CounterRng {
                    counter: self.counter + (h / 4) as u64,
                    ..*self
                };
                crate::par::join(|| self.fill_normal(a), || second.fill_normal(b));
                *self = second;
            }
        }
    }

    /// [`Self::fill_normal`] on this thread.
    fn fill_normal_here(&mut self, out: &mut [f32]) {
        for chunk in out.chunks_mut(4) {
            let b = self.next_bits();
            let (z0, z1) = box_muller(b[0], b[1]);
            let (z2, z3) = box_muller(b[2], b[3]);
            chunk
                .iter_mut()
                .zip([z0, z1, z2, z3])
                .for_each(|(o, z)| *o = z);
        }
    }

    /// Advance as a fill of `values` draws would (a block of 4 per started chunk): the draws
    /// were made elsewhere from the same counters (the device's kernels).
    pub fn skip(&mut self, values: usize) {
        self.counter += values.div_ceil(4) as u64;
    }

    /// A uniform uniform integer in `[0, n)` for each slot of `out` (multiply-shift).
    pub fn fill_index(&mut self, n: usize, out: &mut [usize]) {
        for chunk in out.chunks_mut(4) {
            let b = self.next_bits();
            chunk
                .iter_mut()
                .zip(b)
                .for_each(|(o, x)| *o = ((x as u64 * n as u64) >> 32) as usize);
        }
    }

    /// One uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f32 {
        unit_uniform(self.next_bits()[0])
    }
}

#[cfg(test)]
mod tests {
    use super::CounterRng;

    /// A fill long enough to be split into tasks draws what block-by-block fills draw, and
    /// leaves the counter where they leave it.
    #[test]
    fn a_long_normal_fill_on_two_threads_equals_fills_of_one_block() {
        let n = 4 * 3 * super::NORMAL_BLOCKS_PER_TASK + 6;
        let mut long = CounterRng::new(5, 3);
        let mut out = vec![0.0f32; n];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| long.fill_normal(&mut out));
        let mut short = CounterRng::new(5, 3);
        let mut want = vec![0.0f32; n];
        want.chunks_mut(4).for_each(|c| short.fill_normal(c));
        assert_eq!(out, want);
        assert_eq!(long.counter, short.counter);
    }
}
