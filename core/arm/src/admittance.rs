//! The free-mass (admittance) model of chapter 4, `M·ẍ + B·ẋ = F`, per axis.

/// One implicit (backward-Euler) step of `M·v̇ + B·v = F` (eq. 4.10–4.12 in velocity form):
/// `v_k = (M·v_{k−1} + F·Δt) / (M + B·Δt)`. Stable for every M, B > 0 and Δt > 0.
///
/// The error against the exact solution depends on the period. For a force step from rest
/// the exact velocity is `F/B·(1 − e^(−λt))` with `λ = B/M`, the discrete one
/// `F/B·(1 − (1 + λΔt)^(−k))`; the largest difference over the whole response is
/// `≈ λΔt / (2e) · F/B` to first order, always below `λΔt/5 · F/B` (the bound a test holds).
/// For the thesis's M = 2 kg, B = 20 N·s/m (λ = 10 /s): 1.8 % of the final speed at 100 Hz,
/// 0.7 % at 250 Hz, 0.18 % at 1 kHz, 0.05 % at 4 kHz. The final speed `F/B` itself is exact at
/// every rate.
#[inline]
pub fn free_mass_velocity(mass: f64, damping: f64, v_prev: f64, force: f64, dt: f64) -> f64 {
    (mass * v_prev + force * dt) / (mass + damping * dt)
}

/// The thesis's detour step (5.1–5.3): one step of the free-mass model from rest,
/// `x_n − x_o = F·Δt² / (M + B·Δt)`.
#[inline]
pub fn detour_displacement(mass: f64, damping: f64, force: f64, dt: f64) -> f64 {
    free_mass_velocity(mass, damping, 0.0, force, dt) * dt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_form_and_velocity_form_agree() {
        // x_k = (F·Δt² + (2M + B·Δt)·x_{k−1} − M·x_{k−2}) / (M + B·Δt)  (4.10)
        let (m, b, dt) = (2.0, 20.0, 0.01);
        let (mut x1, mut x2, mut x, mut v) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..500 {
            let f = if k < 300 { 3.0 } else { -1.0 };
            let xp = (f * dt * dt + (2.0 * m + b * dt) * x1 - m * x2) / (m + b * dt);
            x2 = x1;
            x1 = xp;
            v = free_mass_velocity(m, b, v, f, dt);
            x += v * dt;
            assert!((x - xp).abs() < 1e-12);
        }
    }

    #[test]
    fn the_error_against_the_exact_solution_stays_under_its_bound_at_every_rate() {
        let (m, b, f) = (2.0, 20.0, 3.0);
        let lambda = b / m;
        for rate in [100.0, 250.0, 1000.0, 4000.0] {
            let dt = 1.0 / rate;
            let mut v = 0.0;
            let mut worst: f64 = 0.0;
            for k in 1..=(2.0 * rate) as usize {
                v = free_mass_velocity(m, b, v, f, dt);
                let exact = f / b * (1.0 - (-lambda * k as f64 * dt).exp());
                worst = worst.max((v - exact).abs());
            }
            let bound = lambda * dt / 5.0 * f / b;
            assert!(
                worst < bound,
                "{rate} Hz: error {worst} over the bound {bound}"
            );
            // The first-order estimate λΔt/(2e) is within 10 % of the real error.
            let estimate = lambda * dt / (2.0 * core::f64::consts::E) * f / b;
            assert!(
                (worst - estimate).abs() < 0.1 * estimate + 1e-12,
                "{rate} Hz: {worst} vs {estimate}"
            );
            assert!((v - f / b).abs() < 1e-9, "the final speed is exact");
        }
    }

    #[test]
    fn the_detour_step_matches_the_printed_formula() {
        let (m, b, dt, f) = (2.0, 20.0, 0.01, 5.0);
        let printed = (f * dt * dt + (2.0 * m + b * dt) * 0.3 - m * 0.3) / (m + b * dt) - 0.3;
        assert!((detour_displacement(m, b, f, dt) - printed).abs() < 1e-12);
    }
}
