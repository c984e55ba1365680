//! `detour_thesis`: the thesis's detour rule (5.1–5.3). From the wrist position `x_o` and the
//! contact force `F` (base frame), the detour point is one backward-Euler step of the
//! free-mass model from rest, `x_n = x_o + gain · F·Δt²/(M + B·Δt)`, so it lies on the free
//! side of the contact. With Δt = 10 ms that step is sub-millimetre; `gain` makes the retreat a
//! useful distance, capped at `max_retreat_m` and clamped into the reachable workspace.
//!
//! The same source builds `chain_detour` (feature `chain`, plugins/chain_detour): the rule on
//! any serial arm from its URDF (`urdf`, `tip`: the wrist link), the wrist by its chain's FK,
//! the workspace the ball its links reach.

use nalgebra::Vector3;
use pliant_arm::WristKinematics;
use pliant_arm::admittance::detour_displacement;
use pliant_sdk::{
    Context, DetourProposal, Fields, ModeReport, Stage, StageError, Tick, Wrench, inputs, outputs,
    parse_config,
};

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;

    pub fn load(
        _: &super::DetourThesisConfig,
        context: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::thesis::load(context)
    }
}

/// Any serial arm, from the URDF the config names.
#[cfg(feature = "chain")]
mod arm {
    pub use pliant_arm::wrist::any_arm::*;

    pub fn load(
        c: &super::DetourThesisConfig,
        _: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::any_arm::load(&c.urdf, c.tip.as_deref())
    }
}

/// Configuration of `detour_thesis`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetourThesisConfig {
    /// M of the detour model [kg] (above 0, at most 1000).
    pub mass_kg: f64,
    /// B of the detour model [N·s/m] (0…10⁵).
    pub damping_n_s_per_m: f64,
    /// Δt of the detour model [s] (the thesis's sample time; above 0, at most 1).
    pub dt_s: f64,
    /// Gain on the displacement (0…10⁶).
    pub gain: f64,
    /// Longest retreat [m] (above 0, at most 0.5).
    pub max_retreat_m: f64,
    /// Distance kept from the workspace boundary [m] (0…0.5). The workspace is the arm's of
    /// the pipeline's robot description (`chain_detour`: the ball its URDF's links reach).
    pub workspace_margin_m: f64,
    /// `chain_detour`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_detour`: the wrist link (the URDF's last link when `None`).
    #[cfg(feature = "chain")]
    pub tip: Option<String>,
}

impl Default for DetourThesisConfig {
    fn default() -> Self {
        DetourThesisConfig {
            mass_kg: 2.0,
            damping_n_s_per_m: 20.0,
            dt_s: 0.01,
            gain: 400.0,
            max_retreat_m: 0.08,
            workspace_margin_m: 0.01,
            #[cfg(feature = "chain")]
            urdf: String::new(),
            #[cfg(feature = "chain")]
            tip: None,
        }
    }
}

inputs! {
    /// Contact wrench (base frame), joints and mode (feedback edges).
    pub struct DetourInputs { wrench: Wrench, joints: arm::Joints, mode: ModeReport }
}
outputs! {
    /// The proposed detour point.
    pub struct DetourOutputs { proposal: DetourProposal }
}

/// The stage.
pub struct DetourThesis {
    config: DetourThesisConfig,
    arm: arm::Arm,
}

impl DetourThesis {
    /// The detour point for wrist `x_o` and force `f`.
    pub fn detour_point(&self, x_o: &Vector3<f64>, f: &Vector3<f64>) -> Vector3<f64> {
        let c = &self.config;
        let mut d =
            f.map(|fi| c.gain * detour_displacement(c.mass_kg, c.damping_n_s_per_m, fi, c.dt_s));
        if d.norm() > c.max_retreat_m {
            d *= c.max_retreat_m / d.norm();
        }
        self.arm
            .clamp_to_workspace(&(x_o + d), c.workspace_margin_m)
    }
}

impl Stage for DetourThesis {
    type Inputs<'a> = DetourInputs<'a>;
    type Outputs<'a> = DetourOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: DetourThesisConfig = parse_config(text)?;
        let f = Fields::of(text);
        f.positive("mass_kg", c.mass_kg, 1e3, "kg")?;
        f.within("damping_n_s_per_m", c.damping_n_s_per_m, 0.0, 1e5, "N·s/m")?;
        f.positive("dt_s", c.dt_s, 1.0, "s")?;
        f.within("gain", c.gain, 0.0, 1e6, "")?;
        f.positive("max_retreat_m", c.max_retreat_m, 0.5, "m")?;
        f.within("workspace_margin_m", c.workspace_margin_m, 0.0, 0.5, "m")?;
        Ok(DetourThesis {
            arm: arm::load(&c, context)?,
            config: c,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: DetourInputs<'_>,
        mut outputs: DetourOutputs<'_>,
    ) -> Result<(), StageError> {
        let (Some(w), Some(j)) = (inputs.wrench.fresh(), inputs.joints.latest()) else {
            return Ok(());
        };
        let f = Vector3::from(w.force);
        // (`chain_detour`: joints of another arm, or not finite, propose nothing)
        let (true, Some(q)) = (f.iter().all(|v| v.is_finite()), arm::joints(&self.arm, j)) else {
            return Ok(());
        };
        let x_o = self.arm.position(&q);
        outputs.proposal.put(DetourProposal {
            point: self.detour_point(&x_o, &f).into(),
            valid: 1,
            ..Default::default()
        });
        Ok(())
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(DetourThesis, "detour_thesis");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(DetourThesis, "chain_detour");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;

    #[test]
    fn the_detour_point_lies_on_the_free_side_of_the_contact() {
        let s = DetourThesis::create(
            "(gain: 1.0, max_retreat_m: 0.5)",
            &pliant_arm::thesis_context(),
        )
        .unwrap();
        let x = Vector3::new(0.3, -0.1, -0.2);
        let f = Vector3::new(-3.0, 1.0, 0.0);
        let d = s.detour_point(&x, &f) - x;
        // x_n − x_o = F·Δt²/(M + B·Δt) = F · 1e-4 / 2.2
        assert!((d - f * (1e-4 / 2.2)).norm() < 1e-15);
        assert!(d.dot(&f) > 0.0);
    }

    #[test]
    fn a_nan_gain_is_refused_where_it_is_written() {
        let e = DetourThesis::create("(\n  gain: NaN)", &pliant_arm::thesis_context())
            .err()
            .expect("refused");
        assert_eq!(e.location, Some((2, 3)), "{e:?}");
        assert!(e.message.contains("`gain` = NaN"), "{e:?}");
    }

    #[test]
    fn the_retreat_is_capped_and_stays_in_the_workspace() {
        let s = DetourThesis::create("(gain: 1e6)", &pliant_arm::thesis_context()).unwrap();
        let x = Vector3::new(0.0, 0.0, -0.5);
        let p = s.detour_point(&x, &Vector3::new(0.0, 0.0, -50.0));
        assert!(p.norm() <= 0.522 - 0.01 + 1e-12);
        assert!((p - x).norm() <= 0.08 + 1e-12);
    }
}

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;

    fn ur5e(config: &str) -> DetourThesis {
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/ur5e.urdf");
        DetourThesis::create(
            &format!("(urdf: {urdf:?}, tip: Some(\"flange\"), {config})"),
            &pliant_arm::thesis_context(),
        )
        .unwrap()
    }

    #[test]
    fn on_the_ur5e_the_detour_point_is_the_thesis_rule_from_the_flange() {
        let s = ur5e("gain: 1.0, max_retreat_m: 0.5");
        let x = Vector3::new(0.4, 0.1, 0.3);
        let f = Vector3::new(-3.0, 1.0, 0.0);
        let d = s.detour_point(&x, &f) - x;
        assert!((d - f * (1e-4 / 2.2)).norm() < 1e-15);
    }

    #[test]
    fn on_the_ur5e_the_retreat_stays_in_the_ball_its_links_reach() {
        let s = ur5e("gain: 1e6");
        let x = Vector3::new(0.0, 0.0, s.arm.reach - 0.02);
        let p = s.detour_point(&x, &Vector3::new(0.0, 0.0, 50.0));
        assert!(p.norm() <= s.arm.reach - 0.01 + 1e-12);
    }

    #[test]
    fn a_missing_urdf_is_said_with_what_to_write() {
        let e = DetourThesis::create("()", &pliant_arm::thesis_context())
            .err()
            .expect("refused");
        assert!(e.message.contains("urdf: \"robots/ur5e.urdf\""), "{e:?}");
    }
}
