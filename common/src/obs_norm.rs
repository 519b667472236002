//! Running mean and variance of observations, and the normalisation the
//! policy and value networks see.
//!
//! `normalised = clip((obs − mean) / sqrt(var + 1e-8), −10, 10)` as
//! Stable-Baselines3's `VecNormalize` (clip_obs = 10) and CleanRL's
//! `NormalizeObservation`. Statistics are merged with the parallel
//! algorithm of Chan, Golub & LeVeque (1979): each actor summarises its raw
//! observations per chunk, and the learner merges the summaries in actor-id
//! order, so the result does not depend on arrival order.

use serde::{Deserialize, Serialize};

/// Added to the variance before the square root.
pub const EPSILON: f64 = 1e-8;
/// Normalised observations are clipped to ±this.
pub const CLIP: f64 = 10.0;

/// Count, mean and sum of squared deviations of a set of observations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsStats {
    /// Number of observations summarised.
    pub count: f64,
    /// Mean per component (one per observation value).
    pub mean: Vec<f64>,
    /// Sum of squared deviations from the mean per component (M2).
    pub m2: Vec<f64>,
}

impl ObsStats {
    /// Statistics of nothing yet, for observations of `dim` values.
    pub fn new(dim: usize) -> ObsStats {
        ObsStats { count: 0.0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }

    /// Values per observation.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds one observation (Welford's update); `obs` holds
    /// [`ObsStats::dim`] values.
    pub fn push(&mut self, obs: &[f32]) {
        debug_assert_eq!(obs.len(), self.dim());
        self.count += 1.0;
        for k in 0..self.dim() {
            let x = f64::from(obs[k]);
            let delta = x - self.mean[k];
            self.mean[k] += delta / self.count;
            self.m2[k] += delta * (x - self.mean[k]);
        }
    }

    /// Merges another summary into this one.
    pub fn merge(&mut self, other: &ObsStats) {
        if other.count == 0.0 {
            return;
        }
        debug_assert_eq!(other.dim(), self.dim());
        let n = self.count + other.count;
        for k in 0..self.dim() {
            let delta = other.mean[k] - self.mean[k];
            self.mean[k] += delta * other.count / n;
            self.m2[k] += other.m2[k] + delta * delta * self.count * other.count / n;
        }
        self.count = n;
    }

    /// Population variance per component (1 where nothing was seen).
    pub fn var(&self) -> Vec<f64> {
        (0..self.dim()).map(|k| if self.count > 0.0 { self.m2[k] / self.count } else { 1.0 }).collect()
    }
}

/// The normaliser in force: statistics to normalise with, or the identity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    /// Whether normalisation is applied at all.
    pub enabled: bool,
    /// Statistics seen so far.
    pub stats: ObsStats,
}

impl ObsNormalizer {
    /// A normaliser that has seen nothing (it starts as the identity: mean 0,
    /// variance 1).
    pub fn new(enabled: bool, dim: usize) -> ObsNormalizer {
        ObsNormalizer { enabled, stats: ObsStats::new(dim) }
    }

    /// Per-component `(mean, 1/std)` to apply, as f32.
    pub fn coefficients(&self) -> (Vec<f32>, Vec<f32>) {
        let dim = self.stats.dim();
        if !self.enabled || self.stats.count == 0.0 {
            return (vec![0.0; dim], vec![1.0; dim]);
        }
        let var = self.stats.var();
        (
            self.stats.mean.iter().map(|&m| m as f32).collect(),
            var.iter().map(|v| (1.0 / (v + EPSILON).sqrt()) as f32).collect(),
        )
    }

    /// Normalises a batch of observations (`[b * dim + k]`) into `out`;
    /// a disabled normaliser copies them unchanged (and unclipped).
    pub fn apply(&self, obs: &[f32], out: &mut [f32]) {
        if !self.enabled {
            out.copy_from_slice(obs);
            return;
        }
        let (mean, inv_std) = self.coefficients();
        apply_with(&mean, &inv_std, obs, out);
    }
}

/// Normalises `obs` into `out` with precomputed coefficients (one pair per
/// observation value; `obs` holds whole observations).
#[inline]
pub fn apply_with(mean: &[f32], inv_std: &[f32], obs: &[f32], out: &mut [f32]) {
    let clip = CLIP as f32;
    let dim = mean.len();
    debug_assert_eq!(inv_std.len(), dim);
    for (o, x) in out.chunks_exact_mut(dim).zip(obs.chunks_exact(dim)) {
        for k in 0..dim {
            o[k] = ((x[k] - mean[k]) * inv_std[k]).clamp(-clip, clip);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBS_DIM: usize = 7;

    fn sample(i: usize) -> [f32; OBS_DIM] {
        std::array::from_fn(|k| ((i * 31 + k * 7) % 23) as f32 * 0.5 - 3.0 + k as f32)
    }

    #[test]
    fn welford_and_merge_match_the_two_pass_formulas() {
        let data: Vec<[f32; OBS_DIM]> = (0..1000).map(sample).collect();
        let mut whole = ObsStats::new(OBS_DIM);
        data.iter().for_each(|o| whole.push(o));
        let (mut a, mut b) = (ObsStats::new(OBS_DIM), ObsStats::new(OBS_DIM));
        data[..377].iter().for_each(|o| a.push(o));
        data[377..].iter().for_each(|o| b.push(o));
        a.merge(&b);
        for k in 0..OBS_DIM {
            let mean = data.iter().map(|o| f64::from(o[k])).sum::<f64>() / 1000.0;
            let var = data.iter().map(|o| (f64::from(o[k]) - mean).powi(2)).sum::<f64>() / 1000.0;
            for s in [&whole, &a] {
                assert!((s.mean[k] - mean).abs() < 1e-12);
                assert!((s.var()[k] - var).abs() < 1e-10 * var.max(1.0));
            }
        }
        assert_eq!(a.count, 1000.0);
    }

    #[test]
    fn normalised_batch_has_zero_mean_unit_variance_and_is_clipped() {
        let data: Vec<f32> = (0..500).flat_map(sample).collect();
        let mut norm = ObsNormalizer::new(true, OBS_DIM);
        data.chunks_exact(OBS_DIM).for_each(|o| norm.stats.push(o));
        let mut out = vec![0.0; data.len()];
        norm.apply(&data, &mut out);
        for k in 0..OBS_DIM {
            let col: Vec<f64> = out.chunks_exact(OBS_DIM).map(|o| f64::from(o[k])).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / col.len() as f64;
            assert!(mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4, "{k}: {mean} {var}");
        }
        let mut far = [0.0f32; OBS_DIM];
        norm.apply(&[1e6; OBS_DIM], &mut far);
        assert!(far.iter().all(|v| *v == 10.0));
    }

    #[test]
    fn disabled_or_empty_normaliser_is_the_identity() {
        let obs = sample(3);
        let mut out = [0.0; OBS_DIM];
        // Enabled but empty: mean 0, variance 1, still clipped to ±10.
        ObsNormalizer::new(true, OBS_DIM).apply(&obs, &mut out);
        assert_eq!(out, obs.map(|v| v.clamp(-10.0, 10.0)));
        let mut n = ObsNormalizer::new(false, OBS_DIM);
        n.stats.push(&sample(1));
        n.stats.push(&sample(2));
        n.apply(&obs, &mut out);
        assert_eq!(out, obs);
    }
}
