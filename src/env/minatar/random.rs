//! numpy's legacy `RandomState`, the generator every MinAtar game draws
//! from: MT19937 seeded as `RandomState(seed)` seeds it, and the three
//! draws the games make (`rand()`, `randint(n)`, `choice` of n items),
//! each consuming the stream exactly as numpy does, so a game seeded alike
//! plays the same episode as the Python package.

/// MT19937's state: 624 words and the position of the next one.
#[derive(Clone)]
pub struct RandomState {
    mt: [u32; N],
    next: usize,
}

const N: usize = 624;
const M: usize = 397;
const MATRIX_A: u32 = 0x9908_b0df;
const UPPER: u32 = 0x8000_0000;
const LOWER: u32 = 0x7fff_ffff;

impl RandomState {
    /// `numpy.random.RandomState(seed)`: Matsumoto and Nishimura's
    /// `init_genrand` on the seed's 32 bits (numpy refuses wider seeds;
    /// callers reduce theirs first).
    pub fn new(seed: u32) -> Self {
        let mut mt = [0u32; N];
        mt[0] = seed;
        for i in 1..N {
            mt[i] = 1_812_433_253u32
                .wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30))
                .wrapping_add(i as u32);
        }
        Self { mt, next: N }
    }

    /// The next 32-bit output.
    pub fn next_u32(&mut self) -> u32 {
        if self.next >= N {
            self.twist();
        }
        let mut y = self.mt[self.next];
        self.next += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// The next 624 words of state.
    fn twist(&mut self) {
        for i in 0..N {
            let y = (self.mt[i] & UPPER) | (self.mt[(i + 1) % N] & LOWER);
            let mag = if y & 1 == 1 { MATRIX_A } else { 0 };
            self.mt[i] = self.mt[(i + M) % N] ^ (y >> 1) ^ mag;
        }
        self.next = 0;
    }

    /// `rand()`: a double in [0, 1) from 53 bits of two outputs.
    pub fn rand(&mut self) -> f64 {
        let a = (self.next_u32() >> 5) as f64;
        let b = (self.next_u32() >> 6) as f64;
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// `randint(n)`: an integer in [0, n), by numpy's masked rejection
    /// (outputs masked to the smallest all-ones number ≥ n − 1, redrawn
    /// while above n − 1); `randint(1)` draws nothing.
    pub fn randint(&mut self, n: u32) -> u32 {
        assert!(n > 0, "randint(0) has no value");
        let top = n - 1;
        if top == 0 {
            return 0;
        }
        let mask = u32::MAX >> top.leading_zeros();
        loop {
            let value = self.next_u32() & mask;
            if value <= top {
                return value;
            }
        }
    }

    /// `choice(items)` of a list without weights: `items[randint(len)]`.
    pub fn choice<T: Copy>(&mut self, items: &[T]) -> T {
        items[self.randint(items.len() as u32) as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values numpy 2.4.6 gives (`RandomState(5)`, `RandomState(0)`).
    #[test]
    fn draws_match_numpys_random_state() {
        let mut r = RandomState::new(5);
        assert_eq!(
            [r.next_u32(), r.next_u32(), r.next_u32()],
            [953_453_411, 236_996_814, 3_739_766_767]
        );
        let mut r = RandomState::new(5);
        assert_eq!(r.rand(), 0.22199317108973948);
        assert_eq!((r.randint(2), r.randint(10), r.randint(3)), (1, 6, 2));
        assert_eq!(r.choice(&[1, 2, 3]), 1);
        assert_eq!(r.rand(), 0.979444999161446);
        assert_eq!((r.randint(100), r.randint(8)), (62, 3));
        let mut r = RandomState::new(0);
        let draws: Vec<u32> = (0..10).map(|_| r.randint(7)).collect();
        assert_eq!(draws, [4, 5, 0, 3, 3, 3, 1, 3, 5, 2]);
    }

    /// A stream past one twist of the state (624 outputs) stays numpy's.
    #[test]
    fn the_stream_continues_across_twists() {
        let mut r = RandomState::new(12_345);
        let last = (0..2000).map(|_| r.next_u32()).last();
        assert_eq!(last, Some(LAST_OF_2000));
    }

    /// `RandomState(12345).randint(0, 2**32, size=2000, dtype=np.uint64)[-1]`.
    const LAST_OF_2000: u32 = 3_374_551_203;
}
