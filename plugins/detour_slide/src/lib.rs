//! `detour_slide`: an alternative detour rule. Retreat `retreat_m` along the contact normal
//! (the direction of the contact force), then slide `slide_m` in the contact plane toward the
//! current target, so the next approach passes beside the obstacle instead of into it.
//! Same ports as `detour_thesis`: swapping the two is one line of `pipeline.ron`.

use nalgebra::Vector3;
use pliant_arm::{ArmGeometry, Robot};
use pliant_sdk::{
    Context, DetourProposal, Fields, JointState, ModeReport, Stage, StageError, Tick, Wrench,
    inputs, outputs, parse_config,
};

/// Configuration of `detour_slide`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetourSlideConfig {
    /// Retreat along the contact normal [m] (0…0.5).
    pub retreat_m: f64,
    /// Slide in the contact plane toward the target [m] (0…0.5).
    pub slide_m: f64,
    /// Distance kept from the workspace boundary [m] (0…0.5; the arm of the robot description).
    pub workspace_margin_m: f64,
}

impl Default for DetourSlideConfig {
    fn default() -> Self {
        DetourSlideConfig {
            retreat_m: 0.02,
            slide_m: 0.05,
            workspace_margin_m: 0.01,
        }
    }
}

inputs! {
    /// Contact wrench (base frame), joints and mode with the target (feedback edges).
    pub struct SlideInputs { wrench: Wrench, joints: JointState, mode: ModeReport }
}
outputs! {
    /// The proposed detour point.
    pub struct SlideOutputs { proposal: DetourProposal }
}

/// The stage.
pub struct DetourSlide {
    config: DetourSlideConfig,
    geometry: ArmGeometry,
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
            self.geometry
                .clamp_to_workspace(&p, self.config.workspace_margin_m),
        )
    }
}

impl Stage for DetourSlide {
    type Inputs<'a> = SlideInputs<'a>;
    type Outputs<'a> = SlideOutputs<'a>;

    const USES_ROBOT: bool = true;

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let c: DetourSlideConfig = parse_config(text)?;
        let f = Fields::of(text);
        f.within("retreat_m", c.retreat_m, 0.0, 0.5, "m")?;
        f.within("slide_m", c.slide_m, 0.0, 0.5, "m")?;
        f.within("workspace_margin_m", c.workspace_margin_m, 0.0, 0.5, "m")?;
        let robot = Robot::from_context(context)?;
        Ok(DetourSlide {
            config: c,
            geometry: robot.geometry,
        })
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: SlideInputs<'_>,
        mut outputs: SlideOutputs<'_>,
    ) -> Result<(), StageError> {
        let (Some(w), Some(_)) = (inputs.wrench.fresh(), inputs.joints.latest()) else {
            return Ok(());
        };
        let x = self.geometry.fk(&inputs.joints.get().position);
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

pliant_sdk::export_stage!(DetourSlide, "detour_slide");

#[cfg(test)]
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
