//! Neural networks of the PPO agent (being written).
