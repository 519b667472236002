//! Neural-network benchmarks (being written).

fn main() {}
