//! `detour_slide`: an alternative detour rule. Retreat `retreat_m` along the contact normal
//! (the direction of the contact force), then slide `slide_m` in the contact plane toward the
//! current target, so the next approach passes beside the obstacle instead of into it.
//! Same ports as `detour_thesis`: swapping the two is one line of `pipeline.ron`.
//!
//! The same source builds `chain_detour_slide` (feature `chain`): the rule on any serial arm
//! from its URDF (`urdf`, `tip`), as `chain_detour` is `detour_thesis`'s.

use nalgebra::Vector3;
use pliant_arm::WristKinematics;
use pliant_sdk::{
    Context, DetourProposal, Fields, ModeReport, Stage, StageError, Tick, Wrench, inputs, outputs,
    parse_config,
};

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;

    pub fn load(
        _: &super::DetourSlideConfig,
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
        c: &super::DetourSlideConfig,
        _: &pliant_sdk::Context<'_>,
    ) -> Result<Arm, pliant_sdk::StageError> {
        pliant_arm::wrist::any_arm::load(&c.urdf, c.tip.as_deref())
    }
}

/// Configuration of `detour_slide`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetourSlideConfig {
    /// Retreat along the contact normal [m] (0…0.5).
    pub retreat_m: f64,
    /// Slide in the contact plane toward the target [m] (0…0.5).
    pub slide_m: f64,
    /// Distance kept from the workspace boundary [m] (0…0.5; the arm of the robot description;
    /// `chain_detour_slide`: the ball its URDF's links reach).
    pub workspace_margin_m: f64,
    /// `chain_detour_slide`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_detour_slide`: the wrist link (the URDF's last link when `None`).
    #[cfg(feature = "chain")]
    pub tip: Option<String>,
}

impl Default for DetourSlideConfig {
    fn default() -> Self {
        DetourSlideConfig {
            retreat_m: 0.02,
            slide_m: 0.05,
            workspace_margin_m: 0.01,
            #[cfg(feature = "chain")]
            urdf: String::new(),
            #[cfg(feature = "chain")]
            tip: None,
        }
    }
}

inputs! {
    /// Contact wrench (base frame), joints and mode with the target (feedback edges).
    pub struct SlideInputs { wrench: Wrench, joints: arm::Joints, mode: ModeReport }
}
outputs! {
    /// The proposed detour point.
    pub struct SlideOutputs { proposal: DetourProposal }
}

/// The stage.
pub struct DetourSlide {
    config: DetourSlideConfig,
    arm: arm::Arm,
}

impl DetourSlide {
    /// Detour point from wrist `x`, force `f` and target `goal`.
    pub fn detour_point(
        &self,
        x: &Vector3<f64>,
        f: &Vector3<f64>,
        goal: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let n = f.try_normalize(1e-9)?;
        let to_goal = goal - x;
        let tangent = (to_goal - n * to_goal.dot(&n))
            .try_normalize(1e-9)
            .unwrap_or_else(|| {
                n.cross(&Vector3::z())
                    .try_normalize(1e-9)
                    .unwrap_or(Vector3::x())
            });
        let p = x + n * self.config.retreat_m + tangent * self.config.slide_m;
        Some(
            self.arm
                .clamp_to_workspace(&p, self.config.workspace_margin_m),
        )
    }
}

impl Stage for DetourSlide {
    type Inputs<'a> = SlideInputs<'a>;
    type Outputs<'a> = SlideOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: DetourSlideConfig = parse_config(text)?;
        let f = Fields::of(text);
        f.within("retreat_m", c.retreat_m, 0.0, 0.5, "m")?;
        f.within("slide_m", c.slide_m, 0.0, 0.5, "m")?;
        f.within("workspace_margin_m", c.workspace_margin_m, 0.0, 0.5, "m")?;
        Ok(DetourSlide {
            arm: arm::load(&c, context)?,
            config: c,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: SlideInputs<'_>,
        mut outputs: SlideOutputs<'_>,
    ) -> Result<(), StageError> {
        // (`chain_detour_slide`: joints of another arm propose nothing)
        let (Some(w), Some(q)) = (
            inputs.wrench.fresh(),
            inputs
                .joints
                .latest()
                .and_then(|j| arm::joints(&self.arm, j)),
        ) else {
            return Ok(());
        };
        let x = self.arm.position(&q);
        let goal = Vector3::from(inputs.mode.get().target);
        if let Some(p) = self.detour_point(&x, &Vector3::from(w.force), &goal) {
            outputs.proposal.put(DetourProposal {
                point: p.into(),
                valid: 1,
                ..Default::default()
            });
        }
        Ok(())
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(DetourSlide, "detour_slide");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(DetourSlide, "chain_detour_slide");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;

    #[test]
    fn retreats_along_the_normal_and_slides_toward_the_goal() {
        let s = DetourSlide::create("()", &pliant_arm::thesis_context()).unwrap();
        let x = Vector3::new(0.3, 0.0, -0.3);
        let p = s
            .detour_point(
                &x,
                &Vector3::new(-2.0, 0.0, 0.0),
                &Vector3::new(0.4, 0.2, -0.3),
            )
            .unwrap();
        let d = p - x;
        assert!(
            (d.x + 0.02).abs() < 1e-12 && (d.y - 0.05).abs() < 1e-12 && d.z.abs() < 1e-12,
            "{d:?}"
        );
        assert!(s.detour_point(&x, &Vector3::zeros(), &x).is_none());
    }
}

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;

    #[test]
    fn on_the_ur5e_the_point_retreats_along_the_normal_and_slides_toward_the_target() {
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/ur5e.urdf");
        let s = DetourSlide::create(
            &format!("(urdf: {urdf:?}, tip: Some(\"flange\"))"),
            &pliant_arm::thesis_context(),
        )
        .unwrap();
        let x = Vector3::new(-0.45, -0.2, 0.4);
        let p = s
            .detour_point(
                &x,
                &Vector3::new(0.0, 0.0, 5.0),
                &Vector3::new(-0.3, -0.2, 0.4),
            )
            .unwrap();
        assert!(
            (p - (x + Vector3::new(0.05, 0.0, 0.02))).norm() < 1e-12,
            "{p:?}"
        );
    }
}
