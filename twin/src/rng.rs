//! Reproducible random numbers from a seed, with no dependency: one
//! generator for every stream the twin draws (the camera's noise, the
//! random base profile's phases, the synthetic telemetry, the emulated
//! gimbal) and for the tests' random cases. The same seed gives the same
//! numbers on every machine and in every build.
//!
//! The twin draws one stream from its seed: a reset of the twin continues
//! that stream (so it does not replay the noise it already drew), and only
//! new parameters start it again from their seed.

/// SplitMix64 (Steele, Lea and Flood, 2014): a 64-bit counter advanced by
/// the golden ratio and mixed. Fast, and good enough for simulation noise
/// and test cases; not for secrets.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    state: u64,
}

/// `2^53`: the values a 53-bit mantissa holds exactly.
const TWO_53: f64 = (1u64 << 53) as f64;

impl Rng {
    /// A generator started from `seed`.
    #[must_use]
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`, in steps of `2^-53`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / TWO_53
    }

    /// Uniform in `(0, 1]`, in steps of `2^-53`: never 0, so its logarithm
    /// is finite.
    pub fn unit_nonzero(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / TWO_53
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in the logarithm from `lo` to `hi` (both positive).
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.range(lo.ln(), hi.ln()).exp()
    }

    /// An index in `0..n` (`n` > 0; the bias, below `n / 2^64`, does not
    /// matter for test cases).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Standard normal samples (Box-Muller on [`Rng`], two per pair of
/// draws), and uniform ones from the same stream: the same seed gives the
/// same run.
#[derive(Debug, Clone)]
pub struct Noise {
    rng: Rng,
    spare: Option<f64>,
}

impl Noise {
    /// A source started from `seed`.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
            spare: None,
        }
    }

    /// Uniform in `(0, 1]` (a normal sample's spare waits for the next
    /// [`Noise::gaussian`]).
    pub fn uniform(&mut self) -> f64 {
        self.rng.unit_nonzero()
    }

    /// A standard normal sample.
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let r = (-2.0 * self.rng.unit_nonzero().ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * self.rng.unit_nonzero();
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_gives_its_published_sequence() {
        // The reference implementation (Vigna, splitmix64.c) from seed 0.
        let mut r = Rng::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn noise_streams_are_the_ones_runs_were_made_with() {
        // The first draws from the twin's seeds as the twin, the emulated
        // gimbal and the synthetic telemetry drew them before this module
        // (sim/noise.rs): runs, recordings and bench figures stay the same.
        let mut n = Noise::new(0);
        let g: Vec<f64> = (0..5).map(|_| n.gaussian()).collect();
        assert_eq!(
            g,
            [
                -0.452_757_740_217_458_07,
                0.207_766_038_934_191_74,
                2.650_605_812_079_669,
                -0.490_422_825_398_647_7,
                -0.988_604_124_624_328_5
            ]
        );
        let mut n = Noise::new(7);
        let u: Vec<f64> = (0..4).map(|_| n.uniform()).collect();
        assert_eq!(
            u,
            [
                0.389_829_748_391_271_6,
                0.016_788_294_528_156_222,
                0.900_760_680_606_883_5,
                0.582_930_293_028_078_2
            ]
        );
        // Uniform draws between normal ones (the emulator's drops and
        // noise) leave the spare normal sample for the next.
        let mut n = Noise::new(0x5A3D_2026);
        let mixed = [
            n.gaussian(),
            n.uniform(),
            n.gaussian(),
            n.uniform(),
            n.gaussian(),
        ];
        assert_eq!(
            mixed,
            [
                1.380_129_613_877_715_5,
                0.507_514_947_961_976_9,
                0.718_946_182_623_533_6,
                0.801_547_793_527_090_9,
                1.430_676_412_027_893_9
            ]
        );
    }

    #[test]
    fn random_base_phases_are_the_ones_runs_were_made_with() {
        // The random profile's first phases from seed 3, as drawn before
        // this module (base/mod.rs), rad.
        let motion = crate::base::BaseMotion::Random {
            axis: crate::base::BaseAxis::Z,
            lo_hz: 1.0,
            hi_hz: 20.0,
            rms_dps: 1.0,
            seed: 3,
        };
        let phases: Vec<f64> = motion.lines().iter().take(4).map(|l| l.phase).collect();
        assert_eq!(
            phases,
            [
                0.712_829_522_308_011_7,
                4.400_073_915_320_092,
                3.851_433_519_050_021_3,
                0.457_835_209_866_604_14
            ]
        );
    }

    #[test]
    fn unit_draws_are_the_top_53_bits() {
        // [0, 1) and (0, 1] from the same bits, one step of 2^-53 apart.
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        for _ in 0..1000 {
            let (x, y) = (a.unit(), b.unit_nonzero());
            assert!((0.0..1.0).contains(&x) && y > 0.0 && y <= 1.0);
            assert_eq!(y - x, 1.0 / TWO_53);
        }
    }

    #[test]
    fn normal_samples_have_zero_mean_and_unit_variance() {
        let mut a = Noise::new(7);
        let mut b = Noise::new(7);
        let xs: Vec<f64> = (0..20_000).map(|_| a.gaussian()).collect();
        assert!(
            xs.iter()
                .zip((0..20_000).map(|_| b.gaussian()))
                .all(|(x, y)| *x == y)
        );
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.03, "{mean}");
        assert!((var - 1.0).abs() < 0.05, "{var}");
        assert_ne!(Noise::new(8).gaussian(), Noise::new(7).gaussian());
    }

    #[test]
    fn ranges_and_indices_stay_inside() {
        let mut r = Rng::new(11);
        for _ in 0..1000 {
            let x = r.range(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&x), "{x}");
            let l = r.log_uniform(1e-3, 10.0);
            assert!((1e-3..=10.0).contains(&l), "{l}");
            assert!(r.below(7) < 7);
        }
    }
}
