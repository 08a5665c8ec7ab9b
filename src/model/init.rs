//! Network initialisation from a generator the caller owns.
//!
//! libtorch draws `uniform_` from one process-wide generator, so two
//! threads that build networks at once (two tests, two seeds of a sweep)
//! interleave their draws and neither gets the weights its seed promises.
//! Here every build takes an [`InitRng`] that belongs to it.
//!
//! The generator is the one PyTorch's CPU generator is: 32-bit MT19937
//! seeded like `torch.manual_seed(seed)` (its low 32 bits), and a uniform
//! draw turned into a float as PyTorch's `uniform_` turns it (24 random
//! bits). So `InitRng::new(s)` gives, value for value, the weights that
//! `torch.manual_seed(s)` followed by the same layer constructors gives;
//! `tests/fixtures/record_torch_init.py` records such draws from PyTorch
//! and `tests/init_parity.rs` compares them.

use tch::{Device, Kind, Tensor};

use crate::config::WeightInit;

const N: usize = 624;
const M: usize = 397;

/// MT19937, the generator behind `torch.manual_seed`, with PyTorch's
/// conversion of its output to uniform floats.
#[derive(Clone)]
pub struct InitRng {
    state: [u32; N],
    index: usize,
}

impl InitRng {
    /// The stream `torch.manual_seed(seed)` starts (PyTorch keeps the low 32 bits).
    pub fn new(seed: u64) -> Self {
        let mut state = [0u32; N];
        state[0] = seed as u32;
        for i in 1..N {
            let prev = state[i - 1];
            state[i] = 1_812_433_253u32
                .wrapping_mul(prev ^ (prev >> 30))
                .wrapping_add(i as u32);
        }
        Self { state, index: N }
    }

    /// The next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        if self.index >= N {
            self.twist();
        }
        let mut y = self.state[self.index];
        self.index += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    fn twist(&mut self) {
        for k in 0..N {
            let y = (self.state[k] & 0x8000_0000) | (self.state[(k + 1) % N] & 0x7fff_ffff);
            let mag = if y & 1 == 1 { 0x9908_b0df } else { 0 };
            self.state[k] = self.state[(k + M) % N] ^ (y >> 1) ^ mag;
        }
        self.index = 0;
    }

    /// One draw from U[lo, hi) as an f32, as PyTorch's `uniform_` makes it:
    /// the low 24 bits as a fraction, scaled into [lo, hi] at f32 bounds.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f32 {
        let (lo, hi) = (lo as f32, hi as f32);
        let x = ((self.next_u32() & 0x00ff_ffff) as f32 * (1.0 / 16_777_216.0)) as f64;
        (x * f64::from(hi - lo) + f64::from(lo)) as f32
    }

    /// A `dims`-shaped tensor of U(−bound, bound) draws on `device`, filled
    /// in row-major order as `Tensor::uniform_` fills it.
    pub fn uniform_tensor(
        &mut self,
        dims: &[i64],
        bound: f64,
        device: Device,
    ) -> Result<Tensor, tch::TchError> {
        let n: i64 = dims.iter().product();
        let mut values = Vec::new();
        values
            .try_reserve_exact(n.max(0) as usize)
            .map_err(|_| tch::TchError::Torch(format!("cannot allocate {n} weights")))?;
        values.extend((0..n).map(|_| self.uniform(-bound, bound)));
        Tensor::f_from_slice(&values)?
            .f_view(dims)?
            .f_to_device(device)
            .and_then(|t| t.f_to_kind(Kind::Float))
    }
}

impl InitRng {
    /// One standard normal draw (Box–Muller over two 32-bit uniforms).
    /// Not the values PyTorch's `normal_` draws: orthogonal weights are
    /// compared with PyTorch's by their properties, not value for value.
    pub fn normal(&mut self) -> f64 {
        let unit = |bits: u32| (f64::from(bits) + 0.5) / 4_294_967_296.0;
        let (u1, u2) = (unit(self.next_u32()), unit(self.next_u32()));
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A `[rows, cols]` matrix with orthonormal rows or columns (whichever
    /// are fewer) times `gain`, made as `torch.nn.init.orthogonal_` makes
    /// it: the Q of a standard normal matrix's QR decomposition (of its
    /// transpose when it is wide), its columns' signs set by R's diagonal.
    pub fn orthogonal_tensor(
        &mut self,
        rows: i64,
        cols: i64,
        gain: f64,
        device: Device,
    ) -> Result<Tensor, tch::TchError> {
        let values: Vec<f64> = (0..rows * cols).map(|_| self.normal()).collect();
        let mut flat = Tensor::f_from_slice(&values)?.f_view([rows, cols])?;
        let wide = rows < cols;
        if wide {
            flat = flat.f_t_()?.f_contiguous()?;
        }
        let (q, r) = Tensor::f_linalg_qr(&flat, "reduced")?;
        let signs = r.f_diagonal(0, 0, 1)?.f_sign()?;
        let mut q = q.f_mul(&signs)?;
        if wide {
            q = q.f_t_()?;
        }
        q.f_mul_scalar(gain)?
            .f_contiguous()?
            .f_to_kind(Kind::Float)?
            .f_to_device(device)
    }
}

/// The gain CleanRL's `layer_init` gives every layer, √2 (ReLU's).
pub const ORTHOGONAL_GAIN: f64 = std::f64::consts::SQRT_2;

/// The weight bound of a layer with `fan_in` inputs per output, as
/// `init` says: PyTorch's default U(±1/√fan_in) or He uniform U(±√(6/fan_in)),
/// computed as `√3 · gain / √fan_in` in f64, the expression libtorch's
/// Kaiming init uses, so the f32 bounds are the same to the bit.
pub fn weight_bound(init: WeightInit, fan_in: i64) -> f64 {
    let gain = match init {
        WeightInit::Pytorch => 0.577_350_269_189_625_8, // √(1/3)
        WeightInit::Kaiming => 2f64.sqrt(),
        // Orthogonal weights have no bound: `orthogonal_tensor` makes them.
        WeightInit::Orthogonal => 0.0,
    };
    3f64.sqrt() * (gain / (fan_in as f64).sqrt())
}

/// The bias bound of a layer with `fan_in` inputs per output, 1/√fan_in.
pub fn bias_bound(fan_in: i64) -> f64 {
    1.0 / (fan_in as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mt19937_matches_the_reference_outputs() {
        // The C++ standard's check: the 10 000th output of mt19937 with its
        // default seed 5489 is 4 123 659 995.
        let mut rng = InitRng::new(5489);
        let last = (0..10_000).map(|_| rng.next_u32()).last();
        assert_eq!(last, Some(4_123_659_995));
        // First outputs for seed 0 (numpy.random.RandomState(0) shares the
        // seeding): 2357136044, 2546248239, 3071714933.
        let mut rng = InitRng::new(0);
        assert_eq!(
            [rng.next_u32(), rng.next_u32(), rng.next_u32()],
            [2_357_136_044, 2_546_248_239, 3_071_714_933]
        );
    }

    #[test]
    fn uniform_stays_inside_its_bounds_and_fills_them() {
        let mut rng = InitRng::new(3);
        let t = rng.uniform_tensor(&[64, 32], 0.25, Device::Cpu).expect("tensor");
        let v = Vec::<f32>::try_from(t.flatten(0, -1)).unwrap_or_default();
        assert_eq!(v.len(), 64 * 32);
        assert!(v.iter().all(|x| x.abs() <= 0.25));
        assert!(v.iter().any(|&x| x > 0.24) && v.iter().any(|&x| x < -0.24));
    }

    /// As `orthogonal_` makes them: Wᵀ W = gain² I for a tall matrix,
    /// W Wᵀ = gain² I for a wide one, and another seed another matrix.
    #[test]
    fn orthogonal_weights_have_orthonormal_rows_or_columns_times_the_gain() {
        for (rows, cols) in [(120, 4), (2, 84), (84, 120)] {
            let w = InitRng::new(1)
                .orthogonal_tensor(rows, cols, ORTHOGONAL_GAIN, Device::Cpu)
                .expect("w");
            assert_eq!(w.size(), [rows, cols]);
            let gram = if rows >= cols {
                w.transpose(0, 1).matmul(&w)
            } else {
                w.matmul(&w.transpose(0, 1))
            };
            let eye = Tensor::eye(rows.min(cols), (Kind::Float, Device::Cpu)) * 2.0;
            let off = (gram - eye).abs().max().double_value(&[]);
            assert!(off < 1e-4, "{rows}×{cols}: Gram matrix off 2·I by {off}");
            let other = InitRng::new(2)
                .orthogonal_tensor(rows, cols, ORTHOGONAL_GAIN, Device::Cpu)
                .expect("w");
            assert!(!w.allclose(&other, 1e-3, 1e-3, false));
        }
        let z: Vec<f64> = {
            let mut rng = InitRng::new(7);
            (0..20_000).map(|_| rng.normal()).collect()
        };
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        let var = z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / z.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.03,
            "mean {mean}, var {var}"
        );
    }

    #[test]
    fn two_generators_with_one_seed_agree_whatever_runs_between() {
        let (mut a, mut b) = (InitRng::new(11), InitRng::new(11));
        let first: Vec<f32> = (0..1000).map(|_| a.uniform(-1.0, 1.0)).collect();
        let _ = InitRng::new(11).next_u32(); // an unrelated generator
        let second: Vec<f32> = (0..1000).map(|_| b.uniform(-1.0, 1.0)).collect();
        assert_eq!(first, second);
    }
}
