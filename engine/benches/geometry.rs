//! Geometry benchmarks (placeholder until filled).
fn main() {}
