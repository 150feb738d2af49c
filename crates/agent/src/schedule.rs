//! Schedules.

/// Linear interpolation from `start` to `end` over `steps`, then `end`.
pub fn linear(start: f64, end: f64, steps: u64, t: u64) -> f64 {
    if steps == 0 {
        return end;
    }
    let f = (t as f64 / steps as f64).min(1.0);
    start + (end - start) * f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        assert_eq!(linear(1.0, 0.1, 100, 0), 1.0);
        assert!((linear(1.0, 0.1, 100, 50) - 0.55).abs() < 1e-12);
        assert!((linear(1.0, 0.1, 100, 1000) - 0.1).abs() < 1e-12);
        assert_eq!(linear(1.0, 0.1, 0, 0), 0.1);
    }
}
