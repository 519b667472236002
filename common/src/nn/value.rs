//! The value function: a separate MLP 7 → 32 → 32 → 1 (the paper's section
//! V-A), as in CleanRL's `ppo_continuous_action.py` `critic`.

use std::f64::consts::SQRT_2;

use super::kernel::Kernel;
use super::mlp::{Mlp, MlpCache};
use super::policy::HIDDEN;
use super::real::Real;
use super::{ShapeError, check_len};
use crate::observation::BASE_OBS_DIM;
use crate::seed::Rng;

/// Layer widths of the value MLP for `obs_dim` inputs.
fn value_sizes(obs_dim: usize) -> [usize; 4] {
    [obs_dim, HIDDEN, HIDDEN, 1]
}

/// Length of the value net's flat parameters for `obs_dim` inputs
/// (256 + 1056 + 33 with the paper's 7).
pub const fn value_num_params(obs_dim: usize) -> usize {
    (obs_dim + 1) * HIDDEN + (HIDDEN + 1) * HIDDEN + (HIDDEN + 1)
}

/// Length of the value net's flat parameters with the paper's 7 inputs: 1345.
pub const VALUE_NUM_PARAMS: usize = value_num_params(BASE_OBS_DIM);

/// Orthogonal-init gains of the value net's layers: √2 for the tanh layers,
/// 1 for the output (CleanRL `layer_init(nn.Linear(64, 1), std=1.0)`,
/// baselines `ppo2`).
pub const VALUE_INIT_GAINS: [f64; 3] = [SQRT_2, SQRT_2, 1.0];

/// The state-value estimate `V(obs)`.
///
/// Its parameters are one flat vector of [`VALUE_NUM_PARAMS`] values laid out
/// as at [`Mlp::layer_ranges`]. Methods that run the network take
/// `&mut self` because they reuse the activation buffers inside.
#[derive(Clone, Debug)]
pub struct Value<T: Real = f32> {
    /// The MLP's shape.
    pub(super) mlp: Mlp,
    /// The flat parameters.
    pub(super) params: Vec<T>,
    /// Activations of the last forward pass, for the loss's backward pass.
    pub(super) cache: MlpCache<T>,
}

impl<T: Real> Value<T> {
    /// A freshly initialised value net: orthogonal weights with
    /// [`VALUE_INIT_GAINS`] drawn from `rng`, zero biases.
    pub fn new(obs_dim: usize, rng: &mut Rng) -> Self {
        let mlp = Mlp::new(&value_sizes(obs_dim));
        let params = mlp.init_orthogonal(&VALUE_INIT_GAINS, rng);
        Value { mlp, params, cache: MlpCache::new() }
    }

    /// A value net for `obs_dim` inputs with the given flat parameters,
    /// which must be [`value_num_params`]`(obs_dim)` long.
    pub fn from_params(obs_dim: usize, params: Vec<T>) -> Result<Self, ShapeError> {
        check_len("value parameters", value_num_params(obs_dim), params.len())?;
        Ok(Value { mlp: Mlp::new(&value_sizes(obs_dim)), params, cache: MlpCache::new() })
    }

    /// The MLP's shape, whose [`Mlp::layer_ranges`] index into
    /// [`Value::params`].
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The flat parameters.
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// The kernel path the value net's passes run on ([`Kernel::active`]
    /// unless changed).
    pub fn kernel(&self) -> Kernel {
        self.cache.kernel()
    }

    /// Runs later passes on `kernel`.
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.cache.set_kernel(kernel);
    }

    /// The flat parameters, for the optimiser.
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// Replaces the flat parameters, which must be as long as the current
    /// ones.
    pub fn set_params(&mut self, params: &[T]) -> Result<(), ShapeError> {
        check_len("value parameters", self.params.len(), params.len())?;
        self.params.copy_from_slice(params);
        Ok(())
    }

    /// Value estimates (`B`) for a batch of observations (`B × obs_dim`).
    /// Makes no allocation once the buffers have seen a batch this large.
    ///
    /// # Panics
    /// If the lengths do not describe the same batch.
    pub fn forward(&mut self, obs: &[T], values: &mut [T]) {
        values.copy_from_slice(self.forward_cached(obs));
    }

    /// Runs the net on `obs` and returns the values (`B`), keeping the
    /// activations for the loss's backward pass.
    pub(super) fn forward_cached(&mut self, obs: &[T]) -> &[T] {
        let dim = self.mlp.input_dim();
        assert_eq!(obs.len() % dim, 0, "observation length {} is not a multiple of {dim}", obs.len());
        self.mlp.forward(&self.params, obs, &mut self.cache)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed;

    const OBS_DIM: usize = BASE_OBS_DIM;

    #[test]
    fn value_net_shape_init_and_batching() {
        let mut value = Value::<f32>::new(OBS_DIM, &mut seed::rng(1, &[]));
        assert_eq!(value.params().len(), 1345);
        assert_eq!(value.mlp().sizes(), &[7, 32, 32, 1]);
        let (_, output_bias) = value.mlp().layer_ranges(2);
        assert_eq!(&value.params()[output_bias], &[0.0]);
        let obs: Vec<f32> = (0..3 * OBS_DIM).map(|k| (k as f32 * 0.37).sin()).collect();
        let mut batched = [0.0; 3];
        value.forward(&obs, &mut batched);
        for b in 0..3 {
            let mut one = [0.0];
            value.forward(&obs[b * OBS_DIM..(b + 1) * OBS_DIM], &mut one);
            assert_eq!(one[0], batched[b]);
        }
        assert!(batched.iter().all(|v| v.is_finite() && *v != 0.0));
        assert!(Value::<f32>::from_params(OBS_DIM, vec![0.0; 1344]).is_err());
    }
}
