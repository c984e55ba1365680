//! `admittance`: the thesis's free-mass model `M·ẍ + B·ẋ = F` per Cartesian axis, in its
//! implicit discretisation (eq. 4.10, velocity form), from the base-frame wrench to a
//! compliant wrist velocity. A dead band ignores small forces; a speed limit caps the output.
//! An unusable wrench (stale, NaN, saturated) resets the model to rest and publishes nothing.

use pliant_arm::admittance::free_mass_velocity;
use pliant_sdk::{
    Context, Fields, FrameId, Stage, StageError, Tick, Twist, Wrench, inputs, outputs, parse_config,
};

/// Configuration of `admittance`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdmittanceConfig {
    /// Virtual mass per axis [kg].
    pub mass_kg: [f64; 3],
    /// Virtual damping per axis [N·s/m].
    pub damping_n_s_per_m: [f64; 3],
    /// Largest wrist speed [m/s]; above 0, at most the Cartesian speed ceiling (0.25 m/s
    /// unless the pipeline's `limits:` raises it).
    pub max_speed_m_s: f64,
    /// Forces below this per axis are ignored [N] (the excess passes, so there is no jump);
    /// 0 up to the contact threshold ceiling.
    pub dead_band_n: f64,
}

impl Default for AdmittanceConfig {
    fn default() -> Self {
        AdmittanceConfig {
            mass_kg: [2.0; 3],
            damping_n_s_per_m: [20.0; 3],
            max_speed_m_s: 0.25,
            dead_band_n: 0.3,
        }
    }
}

inputs! {
    /// The base-frame wrench.
    pub struct AdmittanceInputs { wrench: Wrench }
}
outputs! {
    /// The compliant wrist velocity.
    pub struct AdmittanceOutputs { twist: Twist }
}

/// The stage: its state is the velocity of the free mass.
pub struct Admittance {
    config: AdmittanceConfig,
    velocity: [f64; 3],
}

impl Admittance {
    /// One update with force `f` [N] over `dt` [s]; returns the new velocity [m/s].
    pub fn update(&mut self, f: [f64; 3], dt: f64) -> [f64; 3] {
        let db = self.config.dead_band_n;
        for i in 0..3 {
            let fi = f[i].signum() * (f[i].abs() - db).max(0.0);
            self.velocity[i] = free_mass_velocity(
                self.config.mass_kg[i],
                self.config.damping_n_s_per_m[i],
                self.velocity[i],
                fi,
                dt,
            );
        }
        let speed = self.velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
        if speed > self.config.max_speed_m_s {
            let k = self.config.max_speed_m_s / speed;
            self.velocity.iter_mut().for_each(|v| *v *= k);
        }
        self.velocity
    }
}

impl Stage for Admittance {
    type Inputs<'a> = AdmittanceInputs<'a>;
    type Outputs<'a> = AdmittanceOutputs<'a>;
    /// What it does inside, per tick (`pliant echo admittance.values`, the recording's
    /// `/admittance/values`): the damping in force (mean over the axes, the B a variable
    /// admittance would change) and the speed it commands.
    const VALUES: &'static [&'static str] = &["damping_n_s_per_m", "speed_m_s"];

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let config: AdmittanceConfig = parse_config(text)?;
        let f = Fields::of(text);
        f.each_positive("mass_kg", &config.mass_kg, 1e3, "kg")?;
        f.each_positive("damping_n_s_per_m", &config.damping_n_s_per_m, 1e5, "N·s/m")?;
        f.at_most(
            "max_speed_m_s",
            config.max_speed_m_s,
            context.limits().cartesian_speed(),
        )?;
        f.within(
            "dead_band_n",
            config.dead_band_n,
            0.0,
            context.limits().contact_threshold_n,
            "N",
        )?;
        Ok(Admittance {
            config,
            velocity: [0.0; 3],
        })
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        inputs: AdmittanceInputs<'_>,
        mut outputs: AdmittanceOutputs<'_>,
    ) -> Result<(), StageError> {
        let usable = inputs.wrench.fresh().filter(|w| {
            w.frame == FrameId::Base as u32
                && w.flags & (Wrench::INVALID | Wrench::SATURATED | Wrench::UNTARED) == 0
                && w.force.iter().all(|f| f.is_finite())
        });
        let damping = self.config.damping_n_s_per_m.iter().sum::<f64>() / 3.0;
        tick.set_value(0, damping);
        let Some(w) = usable else {
            self.velocity = [0.0; 3];
            tick.set_value(1, 0.0);
            return Ok(());
        };
        let v = self.update(w.force, tick.dt());
        tick.set_value(1, v.iter().map(|c| c * c).sum::<f64>().sqrt());
        outputs.twist.put(Twist {
            linear: v,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(Admittance, "admittance");

#[cfg(test)]
mod tests {
    use super::*;

    use pliant_sdk::MotionLimits;

    /// Under pliant's outer ceilings (1 m/s), so the speed limit stays out of the way.
    fn model(m: f64, b: f64) -> Admittance {
        let raised = Context::new(None, MotionLimits::OUTER);
        Admittance::create(&format!("(mass_kg: ({m}, {m}, {m}), damping_n_s_per_m: ({b}, {b}, {b}), dead_band_n: 0.0, max_speed_m_s: 1.0)"), &raised).unwrap()
    }

    #[test]
    fn it_publishes_its_damping_and_the_speed_it_commands() {
        use pliant_sdk::testing::TestStage;
        let mut t =
            TestStage::<Admittance>::new("(damping_n_s_per_m: (10.0, 20.0, 30.0))").unwrap();
        t.set_input(
            "wrench",
            Wrench {
                frame: FrameId::Base as u32,
                force: [2.0, 0.0, 0.0],
                ..Default::default()
            },
        );
        t.step().unwrap();
        assert_eq!(t.value("damping_n_s_per_m"), Some(20.0));
        let v = t.output::<Twist>("twist").unwrap().linear;
        assert_eq!(t.value("speed_m_s"), Some(v[0].abs()));
        assert_eq!(t.value("no_such_value"), None);
    }

    #[test]
    fn a_speed_limit_above_the_ceiling_and_a_nan_dead_band_are_refused_where_written() {
        let default = Context::new(None, MotionLimits::DEFAULT);
        let e = Admittance::create("(max_speed_m_s: 17.0)", &default)
            .err()
            .expect("refused");
        assert_eq!(e.location, Some((1, 2)));
        assert!(
            e.message.contains("above its ceiling 0.25 m/s"),
            "{}",
            e.message
        );
        let e = Admittance::create("(dead_band_n: NaN)", &default)
            .err()
            .expect("refused");
        assert!(e.message.contains("`dead_band_n` = NaN"), "{}", e.message);
        assert!(Admittance::create("(mass_kg: (2.0, inf, 2.0))", &default).is_err());
    }

    fn rise(m: f64, b: f64, f: f64, steps: usize) -> f64 {
        let mut a = model(m, b);
        (0..steps)
            .map(|_| a.update([f, 0.0, 0.0], 0.001)[0])
            .last()
            .unwrap()
    }

    #[test]
    fn larger_mass_slows_the_rise() {
        assert!(rise(1.0, 20.0, 5.0, 50) > rise(4.0, 20.0, 5.0, 50));
    }

    #[test]
    fn larger_damping_lowers_the_steady_speed_to_f_over_b() {
        for b in [10.0, 20.0, 40.0] {
            let v = rise(2.0, b, 5.0, 20_000);
            assert!((v - 5.0 / b).abs() < 1e-9, "B = {b}: {v}");
        }
        assert!(rise(2.0, 40.0, 5.0, 20_000) < rise(2.0, 10.0, 5.0, 20_000));
    }

    #[test]
    fn the_wrist_comes_to_rest_when_the_push_ends_and_energy_only_decreases() {
        let mut a = model(2.0, 20.0);
        for _ in 0..500 {
            a.update([3.0, -1.0, 2.0], 0.001);
        }
        let mut energy = f64::INFINITY;
        for _ in 0..5000 {
            let v = a.update([0.0; 3], 0.001);
            let e = 0.5 * 2.0 * v.iter().map(|x| x * x).sum::<f64>();
            assert!(e <= energy, "kinetic energy grew without a force");
            energy = e;
        }
        assert!(energy < 1e-12);
    }

    #[test]
    fn the_implicit_form_is_stable_where_explicit_euler_diverges() {
        // B·Δt/M = 4 > 2: explicit Euler v += (F − B·v)/M·Δt oscillates with growing amplitude.
        let (m, b, dt, f) = (0.05, 20.0, 0.01, 1.0);
        let (mut explicit, mut a) = (0.0_f64, model(m, b));
        let mut implicit = 0.0;
        for _ in 0..100 {
            explicit += (f - b * explicit) / m * dt;
            implicit = a.update([f, 0.0, 0.0], dt)[0];
        }
        assert!(
            explicit.abs() > 1e6,
            "explicit Euler should have diverged: {explicit}"
        );
        assert!((implicit - f / b).abs() < 1e-9);
    }

    #[test]
    fn the_dead_band_and_speed_limit_hold() {
        let mut a = Admittance::create(
            "(dead_band_n: 1.0, max_speed_m_s: 0.1)",
            &Context::new(None, MotionLimits::DEFAULT),
        )
        .unwrap();
        assert_eq!(a.update([0.9, -0.9, 0.5], 0.001), [0.0; 3]);
        for _ in 0..10_000 {
            a.update([50.0, 0.0, 0.0], 0.001);
        }
        assert!((a.velocity[0] - 0.1).abs() < 1e-12);
    }
}
