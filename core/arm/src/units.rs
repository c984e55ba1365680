//! The thesis's units and numbers, converted to SI once.

/// The divisor the thesis's calibration (4.1) uses.
pub const G: f64 = 9.8;
/// Standard gravity [m/s²], to turn gram-force into newtons.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// One thesis force unit ("mNt") in newtons: the calibration divides grams by 9.8, so
/// 1000 g reads ≈ 100 units; one unit is 9.8 g-force ≈ 0.0961 N.
pub const THESIS_FORCE_UNIT_N: f64 = 9.8e-3 * STANDARD_GRAVITY;

/// Per-axis calibration gains of eq. (4.1), counts → N: `0.566153592 g/count / 9.8 × unit`.
/// Fx, Fy, Fz; the thesis calibrates no torque channel, so torque gains default to the
/// force gains scaled by a nominal 0.01 m lever (documented, not measured).
pub const THESIS_FORCE_GAINS_N_PER_COUNT: [f64; 3] = [
    0.566153592 / G * THESIS_FORCE_UNIT_N,
    0.536743537 / G * THESIS_FORCE_UNIT_N,
    1.430475316 / G * THESIS_FORCE_UNIT_N,
];

/// Contact threshold of the safety design: 8 thesis units ≈ 0.77 N.
pub const THESIS_CONTACT_THRESHOLD_N: f64 = 8.0 * THESIS_FORCE_UNIT_N;

/// Converts newtons to thesis force units (for quoting its figures).
pub fn newtons_to_thesis_units(f: f64) -> f64 {
    f / THESIS_FORCE_UNIT_N
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gains_match_the_thesis_notes() {
        let g = THESIS_FORCE_GAINS_N_PER_COUNT;
        assert!((g[0] - 5.552e-3).abs() < 1e-6, "{}", g[0]);
        assert!((g[1] - 5.264e-3).abs() < 1e-6, "{}", g[1]);
        assert!((g[2] - 1.4028e-2).abs() < 1e-5, "{}", g[2]);
        assert!((THESIS_CONTACT_THRESHOLD_N - 0.768).abs() < 1e-3);
        // 1000 g on the z axis reads about 100 thesis units.
        assert!((newtons_to_thesis_units(1.0 * STANDARD_GRAVITY) - 102.04).abs() < 0.01);
    }
}
