//! Seed derivation: one run seed fans out into independent streams.
//!
//! Actor `a`, environment `e` of a run with seed `s` draws from the stream
//! seeded by `derive(s, &[a, e])`. The derivation folds each index into the
//! state with SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom
//! number generators", OOPSLA 2014), whose finaliser is a bijection with good
//! avalanche, so neighbouring indices give unrelated seeds. The resulting
//! 64-bit seed initialises a Xoshiro256++ generator through
//! `SeedableRng::seed_from_u64` (which itself expands with SplitMix64).
//! Nothing here ever reads time or an OS source.

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

/// The generator used for every stream in the project.
pub type Rng = Xoshiro256PlusPlus;

/// One SplitMix64 output step applied to `x`.
#[inline]
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Derives the seed of a sub-stream from a run seed and a path of indices
/// (for example `[actor_id, env_index]`).
pub fn derive(run_seed: u64, path: &[u64]) -> u64 {
    path.iter().fold(splitmix64(run_seed), |state, &index| splitmix64(state ^ splitmix64(index)))
}

/// A generator for the sub-stream `path` of `run_seed`.
pub fn rng(run_seed: u64, path: &[u64]) -> Rng {
    Rng::seed_from_u64(derive(run_seed, path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng as _;

    #[test]
    fn derivation_is_deterministic_and_separates_paths() {
        assert_eq!(derive(7, &[0, 1]), derive(7, &[0, 1]));
        assert_ne!(derive(7, &[0, 1]), derive(7, &[1, 0]));
        assert_ne!(derive(7, &[0, 1]), derive(8, &[0, 1]));
        assert_ne!(derive(7, &[0]), derive(7, &[0, 0]));
        let mut a = rng(1, &[2, 3]);
        let mut b = rng(1, &[2, 3]);
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn splitmix64_matches_reference_value() {
        // First output of the reference SplitMix64 seeded with 0
        // (Vigna's splitmix64.c: state += golden gamma, then mix).
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
    }
}
