//! Motion ceilings: the largest speed, acceleration, contact threshold and joint speed any
//! stage may be configured with (or any target may ask for).
//!
//! Every pipeline runs under a [`MotionLimits`]: the defaults below, unless its `limits:`
//! block raises one explicitly — and then `pliant run` prints the raised limits at start. A
//! stage reads them from [`crate::Context::limits`] in `create` and refuses a setting above a
//! ceiling with [`crate::Fields::at_most`], located in the pipeline file.

/// One ceiling: its value and the name of the `limits:` field that raises it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ceiling {
    /// The largest allowed value.
    pub value: f64,
    /// The field of the pipeline's `limits:` block that sets it, e.g. `cartesian_speed_m_s`.
    pub field: &'static str,
    /// Its unit, for messages (`m/s`).
    pub unit: &'static str,
}

/// The motion ceilings in force for a pipeline (SI units). Passed to every stage's `create`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionLimits {
    /// Largest Cartesian speed of the wrist [m/s]: the cruise speed of motion, the admittance's
    /// speed limit and any target's speed. Default 0.25 m/s, the *reduced speed* of
    /// ISO 10218-1:2011 §5.6 (250 mm/s at the tool centre point).
    pub cartesian_speed_m_s: f64,
    /// Largest Cartesian acceleration [m/s²]. Default 2.5 m/s² — pliant's choice, not a
    /// standard's: it stops the reduced speed 0.25 m/s within 0.1 s and 12.5 mm (v²/2a).
    pub cartesian_accel_m_s2: f64,
    /// Largest contact-detection threshold per axis [N]. Default 65 N, the lowest
    /// quasi-static contact force of ISO/TS 15066:2016 Table A.2 (the face): a threshold above
    /// it would let a clamping contact exceed it before it is detected.
    pub contact_threshold_n: f64,
    /// Largest joint speed [rad/s] (the robot description's joint speeds). Default 2π rad/s
    /// (360 °/s), the fastest joints (the wrist) of the UR series of collaborative arms; the
    /// thesis arm's fastest joint, θ3, turns at 57.6 rpm ≈ 6.03 rad/s (Table 2.1).
    pub joint_speed_rad_s: f64,
}

impl MotionLimits {
    /// The ceilings of a pipeline without a `limits:` block (sources on each field).
    pub const DEFAULT: MotionLimits = MotionLimits {
        cartesian_speed_m_s: 0.25,
        cartesian_accel_m_s2: 2.5,
        contact_threshold_n: 65.0,
        joint_speed_rad_s: core::f64::consts::TAU,
    };

    /// How far a `limits:` block may raise each ceiling: pliant's outer bound (four times the
    /// default). A faster or harder arm is beyond what pliant is built and tested for.
    pub const OUTER: MotionLimits = MotionLimits {
        cartesian_speed_m_s: 1.0,
        cartesian_accel_m_s2: 10.0,
        contact_threshold_n: 260.0,
        joint_speed_rad_s: 4.0 * core::f64::consts::TAU,
    };

    /// The Cartesian speed ceiling.
    pub fn cartesian_speed(&self) -> Ceiling {
        Ceiling {
            value: self.cartesian_speed_m_s,
            field: "cartesian_speed_m_s",
            unit: "m/s",
        }
    }

    /// The Cartesian acceleration ceiling.
    pub fn cartesian_accel(&self) -> Ceiling {
        Ceiling {
            value: self.cartesian_accel_m_s2,
            field: "cartesian_accel_m_s2",
            unit: "m/s²",
        }
    }

    /// The contact threshold ceiling.
    pub fn contact_threshold(&self) -> Ceiling {
        Ceiling {
            value: self.contact_threshold_n,
            field: "contact_threshold_n",
            unit: "N",
        }
    }

    /// The joint speed ceiling.
    pub fn joint_speed(&self) -> Ceiling {
        Ceiling {
            value: self.joint_speed_rad_s,
            field: "joint_speed_rad_s",
            unit: "rad/s",
        }
    }

    /// Every ceiling with its default and its outer bound, in declaration order.
    pub fn each(&self) -> [(Ceiling, f64, f64); 4] {
        let (d, o) = (Self::DEFAULT, Self::OUTER);
        [
            (
                self.cartesian_speed(),
                d.cartesian_speed_m_s,
                o.cartesian_speed_m_s,
            ),
            (
                self.cartesian_accel(),
                d.cartesian_accel_m_s2,
                o.cartesian_accel_m_s2,
            ),
            (
                self.contact_threshold(),
                d.contact_threshold_n,
                o.contact_threshold_n,
            ),
            (self.joint_speed(), d.joint_speed_rad_s, o.joint_speed_rad_s),
        ]
    }

    /// The ceilings raised above their defaults: (ceiling, default).
    pub fn raised(&self) -> Vec<(Ceiling, f64)> {
        self.each()
            .into_iter()
            .filter(|(c, d, _)| c.value > *d)
            .map(|(c, d, _)| (c, d))
            .collect()
    }

    /// The first ceiling that is not a finite positive number within [`MotionLimits::OUTER`]:
    /// (field, what to write instead).
    pub fn problem(&self) -> Option<(&'static str, String)> {
        self.each().into_iter().find_map(|(c, _, outer)| {
            (!(c.value.is_finite() && c.value > 0.0 && c.value <= outer)).then(|| {
                (
                    c.field,
                    format!(
                        "`{}` = {} must be a number in (0, {outer}] {}; pliant is not built for more",
                        c.field, c.value, c.unit
                    ),
                )
            })
        })
    }
}

impl Default for MotionLimits {
    fn default() -> Self {
        MotionLimits::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_within_the_outer_bound_and_nothing_is_raised() {
        assert_eq!(MotionLimits::DEFAULT.problem(), None);
        assert!(MotionLimits::DEFAULT.raised().is_empty());
        assert_eq!(MotionLimits::OUTER.problem(), None);
    }

    #[test]
    fn a_raised_ceiling_is_listed_and_one_beyond_the_outer_bound_is_refused() {
        let l = MotionLimits {
            cartesian_speed_m_s: 0.5,
            ..MotionLimits::DEFAULT
        };
        let raised = l.raised();
        assert_eq!(raised.len(), 1);
        assert_eq!(
            (raised[0].0.field, raised[0].1),
            ("cartesian_speed_m_s", 0.25)
        );
        for bad in [f64::NAN, f64::INFINITY, 0.0, -1.0, 1.5] {
            let l = MotionLimits {
                cartesian_speed_m_s: bad,
                ..MotionLimits::DEFAULT
            };
            assert_eq!(
                l.problem().map(|p| p.0),
                Some("cartesian_speed_m_s"),
                "{bad}"
            );
        }
    }
}
