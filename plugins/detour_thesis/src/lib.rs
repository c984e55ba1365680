//! `detour_thesis`: the thesis's detour rule (5.1–5.3). From the wrist position `x_o` and the
//! contact force `F` (base frame), the detour point is one backward-Euler step of the
//! free-mass model from rest, `x_n = x_o + gain · F·Δt²/(M + B·Δt)`, so it lies on the free
//! side of the contact. With Δt = 10 ms that step is sub-millimetre; `gain` makes the retreat a
//! useful distance, capped at `max_retreat_m` and clamped into the reachable workspace.

use nalgebra::Vector3;
use pliant_arm::ArmGeometry;
use pliant_arm::admittance::detour_displacement;
use pliant_sdk::{
    DetourProposal, JointState, ModeReport, Stage, StageError, Tick, Wrench, inputs, outputs,
    parse_config,
};

/// Configuration of `detour_thesis`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetourThesisConfig {
    /// M of the detour model [kg].
    pub mass_kg: f64,
    /// B of the detour model [N·s/m].
    pub damping_n_s_per_m: f64,
    /// Δt of the detour model [s] (the thesis's sample time).
    pub dt_s: f64,
    /// Gain on the displacement.
    pub gain: f64,
    /// Longest retreat [m].
    pub max_retreat_m: f64,
    /// Distance kept from the workspace boundary [m].
    pub workspace_margin_m: f64,
    /// Arm geometry.
    pub geometry: ArmGeometry,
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
            geometry: ArmGeometry::default(),
        }
    }
}

inputs! {
    /// Contact wrench (base frame), joints and mode (feedback edges).
    pub struct DetourInputs { wrench: Wrench, joints: JointState, mode: ModeReport }
}
outputs! {
    /// The proposed detour point.
    pub struct DetourOutputs { proposal: DetourProposal }
}

/// The stage.
pub struct DetourThesis {
    config: DetourThesisConfig,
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
        c.geometry
            .clamp_to_workspace(&(x_o + d), c.workspace_margin_m)
    }
}

impl Stage for DetourThesis {
    type Inputs<'a> = DetourInputs<'a>;
    type Outputs<'a> = DetourOutputs<'a>;

    fn create(config: &str) -> Result<Self, StageError> {
        Ok(DetourThesis {
            config: parse_config(config)?,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: DetourInputs<'_>,
        mut outputs: DetourOutputs<'_>,
    ) -> Result<(), StageError> {
        let (Some(w), Some(_)) = (inputs.wrench.fresh(), inputs.joints.latest()) else {
            return Ok(());
        };
        let f = Vector3::from(w.force);
        if !f.iter().all(|v| v.is_finite()) {
            return Ok(());
        }
        let x_o = self.config.geometry.fk(&inputs.joints.get().position);
        outputs.proposal.put(DetourProposal {
            point: self.detour_point(&x_o, &f).into(),
            valid: 1,
            ..Default::default()
        });
        Ok(())
    }
}

pliant_sdk::export_stage!(DetourThesis, "detour_thesis");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detour_point_lies_on_the_free_side_of_the_contact() {
        let s = DetourThesis::create("(gain: 1.0, max_retreat_m: 1.0)").unwrap();
        let x = Vector3::new(0.3, -0.1, -0.2);
        let f = Vector3::new(-3.0, 1.0, 0.0);
        let d = s.detour_point(&x, &f) - x;
        // x_n − x_o = F·Δt²/(M + B·Δt) = F · 1e-4 / 2.2
        assert!((d - f * (1e-4 / 2.2)).norm() < 1e-15);
        assert!(d.dot(&f) > 0.0);
    }

    #[test]
    fn the_retreat_is_capped_and_stays_in_the_workspace() {
        let s = DetourThesis::create("(gain: 1e6)").unwrap();
        let x = Vector3::new(0.0, 0.0, -0.5);
        let p = s.detour_point(&x, &Vector3::new(0.0, 0.0, -50.0));
        assert!(p.norm() <= 0.522 - 0.01 + 1e-12);
        assert!((p - x).norm() <= 0.08 + 1e-12);
    }
}
