//! `sim_ft_sensor`: a simulated wrist force/torque sensor.
//!
//! Each tick it takes the fed-back joint state, finds the wrist point by FK, adds up the
//! scenario's push and the obstacles' contact forces there (base frame), rotates them into the
//! sensor frame and turns them into raw counts — the inverse of the calibration stage — with
//! bias, seeded Gaussian noise, 16-bit saturation and scripted faults. It asks the runtime to
//! stop when the scenario ends. The arm and the sensor's mounting come from the pipeline's
//! robot description: the simulated world is the arm the other stages drive.
//!
//! The same source builds `chain_sim_sensor` (feature `chain`, plugins/chain_sim_sensor): the
//! sensor on any serial arm from its URDF (`urdf`, `sensor_link`; the wrist point and the
//! sensor's orientation are that link's frame by the chain's FK; `start`: the joints before
//! the first are measured, as the drive's `start`). A scenario's places are in the arm's base
//! frame: one written for the thesis arm is not one for another arm.

use nalgebra::{Matrix3, Vector3};
use pliant_arm::WristKinematics;
use pliant_arm::scenario::{FaultKind, Scenario, World};
use pliant_arm::units::THESIS_FORCE_GAINS_N_PER_COUNT;
use pliant_sdk::{
    Context, Fields, RawCounts, Stage, StageError, Tick, inputs, outputs, parse_config,
};

/// The thesis arm, from the pipeline's robot description.
#[cfg(not(feature = "chain"))]
mod arm {
    pub use pliant_arm::wrist::thesis::*;

    /// The arm and the joints it starts at (the scenario's start, solved).
    pub fn load(
        _: &super::SimSensorConfig,
        context: &pliant_sdk::Context<'_>,
        scenario: &pliant_arm::scenario::Scenario,
    ) -> Result<(Arm, [f64; 4]), pliant_sdk::StageError> {
        let robot = pliant_arm::Robot::from_context(context)?;
        let start = robot.joints_at(scenario.start)?;
        Ok((Arm::of(&robot), start))
    }
}

/// Any serial arm, from the URDF the config names.
#[cfg(feature = "chain")]
mod arm {
    pub use pliant_arm::wrist::any_arm::*;

    /// The arm (base to the sensor's link) and the joints it starts at (`start`).
    pub fn load(
        c: &super::SimSensorConfig,
        _: &pliant_sdk::Context<'_>,
        _: &pliant_arm::scenario::Scenario,
    ) -> Result<(Arm, pliant_arm::ArmJoints), pliant_sdk::StageError> {
        let link = (!c.sensor_link.is_empty()).then_some(c.sensor_link.as_str());
        let chain = pliant_arm::chain::Chain::load_arm(&c.urdf, link)?;
        let start = chain.start_joints(&c.start, "start", &c.urdf)?;
        Ok((Arm::new(chain), pliant_arm::ArmJoints::of(&start)))
    }
}

/// One set of the arm's joint values.
type Joints = <arm::Arm as WristKinematics>::Joints;

/// Configuration of `sim_ft_sensor`.
#[derive(serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSensorConfig {
    /// Scenario file (RON), relative to the working directory.
    pub scenario: String,
    /// Newtons (or N·m) per count of each channel (above 0, at most 1000); default: the
    /// thesis's force gains.
    pub gains: [f64; 6],
    /// Channel range [counts] (1…2³¹−1); beyond it the sensor saturates.
    pub full_scale_counts: i32,
    /// A folder to write what became of the scenario's free bodies into, at the end
    /// (`world.summary.ron`: whether each bottle rocked, slid or tipped over); `None`: nowhere.
    pub report_dir: Option<String>,
    /// `chain_sim_sensor`: the arm's URDF.
    #[cfg(feature = "chain")]
    pub urdf: String,
    /// `chain_sim_sensor`: the link the sensor measures in (the URDF's last link when empty).
    #[cfg(feature = "chain")]
    pub sensor_link: String,
    /// `chain_sim_sensor`: the joints before the first are measured (the drive's `start`).
    #[cfg(feature = "chain")]
    pub start: pliant_arm::chain::JointValues,
}

impl Default for SimSensorConfig {
    fn default() -> Self {
        let g = THESIS_FORCE_GAINS_N_PER_COUNT;
        SimSensorConfig {
            scenario: String::new(),
            gains: [g[0], g[1], g[2], g[0] * 0.01, g[1] * 0.01, g[2] * 0.01],
            full_scale_counts: 32767,
            report_dir: None,
            #[cfg(feature = "chain")]
            urdf: String::new(),
            #[cfg(feature = "chain")]
            sensor_link: String::new(),
            #[cfg(feature = "chain")]
            start: Default::default(),
        }
    }
}

inputs! {
    /// The measured joints (a feedback edge from the drive).
    pub struct SimSensorInputs { joints: arm::Joints }
}
outputs! {
    /// Raw sensor counts.
    pub struct SimSensorOutputs { counts: RawCounts }
}

/// The stage.
pub struct SimFtSensor {
    config: SimSensorConfig,
    arm: arm::Arm,
    scenario: Scenario,
    /// The free bodies (bottles) and their state.
    world: World,
    start_joints: Joints,
    last_wrist: Option<Vector3<f64>>,
    rng: u64,
    sample: u32,
    stuck: Option<RawCounts>,
}

impl SimFtSensor {
    fn gaussian(&mut self) -> f64 {
        // xorshift64* and Box–Muller: deterministic for a seed.
        let mut next = || {
            self.rng ^= self.rng >> 12;
            self.rng ^= self.rng << 25;
            self.rng ^= self.rng >> 27;
            ((self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5)
                / (1u64 << 53) as f64
        };
        let (u1, u2) = (next(), next());
        (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
    }

    /// Counts for a base-frame force at joint angles `q` (no noise, no faults).
    pub fn counts_for(&self, force_base: &Vector3<f64>, q: &Joints) -> [i32; 6] {
        self.counts_at(force_base, &self.arm.wrist(q).1)
    }

    /// Counts for a base-frame force with the sensor at orientation `r` (base ← sensor).
    fn counts_at(&self, force_base: &Vector3<f64>, r: &Matrix3<f64>) -> [i32; 6] {
        let fs = r.transpose() * force_base;
        let fs = [fs.x, fs.y, fs.z, 0.0, 0.0, 0.0];
        let fsc = self.config.full_scale_counts as f64;
        core::array::from_fn(|i| {
            ((fs[i] / self.config.gains[i]).round() + self.scenario.bias_counts[i] as f64)
                .clamp(-fsc, fsc) as i32
        })
    }
}

/// The named values of the bottles' poses: per bottle 1, 2 its centre and axis.
const BOTTLE_VALUES: [&str; 12] = [
    "bottle_1_x_m",
    "bottle_1_y_m",
    "bottle_1_z_m",
    "bottle_1_axis_x",
    "bottle_1_axis_y",
    "bottle_1_axis_z",
    "bottle_2_x_m",
    "bottle_2_y_m",
    "bottle_2_z_m",
    "bottle_2_axis_x",
    "bottle_2_axis_y",
    "bottle_2_axis_z",
];

impl SimFtSensor {
    /// Sets the bottles' pose values for this tick.
    fn say_bottles(&self, tick: &mut Tick) {
        let bottles = self.scenario.obstacles.iter().filter_map(|o| match *o {
            pliant_arm::scenario::Obstacle::Bottle {
                base,
                radius,
                height,
                ..
            } => Some((base, radius, height)),
            _ => None,
        });
        for (k, ((base, radius, height), state)) in
            bottles.zip(&self.world.bottles).take(2).enumerate()
        {
            let (centre, axis) = state.pose(base, radius, height);
            for (i, v) in centre.into_iter().chain(axis).enumerate() {
                tick.set_value(6 * k + i, v);
            }
        }
    }
}

impl Stage for SimFtSensor {
    type Inputs<'a> = SimSensorInputs<'a>;
    type Outputs<'a> = SimSensorOutputs<'a>;

    const USES_ROBOT: bool = arm::USES_ROBOT;
    /// Where the scenario's first two bottles are (0 for a bottle the scenario lacks): the
    /// centre of each cylinder [m] and the unit direction of its axis (what a 3-D view poses
    /// it by; `pliant record` and `pliant view` draw it).
    const VALUES: &'static [&'static str] = &BOTTLE_VALUES;

    fn create(text: &str, context: &Context<'_>) -> Result<Self, StageError> {
        let config: SimSensorConfig = parse_config(text)?;
        if config.scenario.is_empty() {
            return Err(
                "set `scenario: \"scenarios/compliance_circles.ron\"` (a scenario file)".into(),
            );
        }
        let f = Fields::of(text);
        f.each_positive("gains", &config.gains, 1e3, "N per count")?;
        f.within(
            "full_scale_counts",
            config.full_scale_counts as f64,
            1.0,
            i32::MAX as f64,
            "counts",
        )?;
        let scenario = Scenario::load(&config.scenario)?;
        let (arm, start_joints) = arm::load(&config, context, &scenario)?;
        let world = World::new(&scenario);
        Ok(SimFtSensor {
            world,
            arm,
            rng: scenario.seed.max(1),
            config,
            scenario,
            start_joints,
            last_wrist: None,
            sample: 0,
            stuck: None,
        })
    }

    /// Says what became of the bottles, and writes it to `report_dir` if set.
    fn stop(&mut self, _tick: &Tick) -> Result<(), StageError> {
        if self.world.bottles.is_empty() {
            return Ok(());
        }
        let mut fields = Vec::new();
        for (k, b) in self.world.bottles.iter().enumerate() {
            let n = k + 1;
            let what = match b.tipped_at_s {
                Some(t) => format!("tipped over at {t:.2} s"),
                None if b.max_tilt > 1e-3 => {
                    format!("rocked (up to {:.1}°) and stood", b.max_tilt.to_degrees())
                }
                None => "stood still".into(),
            };
            eprintln!(
                "sim_ft_sensor: bottle {n} {what}; largest push {:.2} N, slid {:.1} mm",
                b.peak_push_n,
                b.slid_m * 1e3
            );
            fields.push(format!(
                "    \"bottle_{n}_tipped\": {},",
                b.tipped_at_s.is_some()
            ));
            fields.push(format!("    \"bottle_{n}_rocked\": {},", b.max_tilt > 1e-3));
            fields.push(format!(
                "    \"bottle_{n}_max_tilt_deg\": {:.2},",
                b.max_tilt.to_degrees()
            ));
            fields.push(format!(
                "    \"bottle_{n}_peak_push_n\": {:.3},",
                b.peak_push_n
            ));
            fields.push(format!(
                "    \"bottle_{n}_slid_mm\": {:.2},",
                b.slid_m * 1e3
            ));
        }
        if let Some(dir) = &self.config.report_dir {
            let path = format!("{dir}/world.summary.ron");
            std::fs::create_dir_all(dir)
                .and_then(|()| std::fs::write(&path, format!("{{\n{}\n}}\n", fields.join("\n"))))
                .map_err(|e| {
                    format!("cannot write {path}: {e}; set `report_dir` to a folder you may write")
                })?;
        }
        Ok(())
    }

    fn step(
        &mut self,
        tick: &mut Tick,
        inputs: SimSensorInputs<'_>,
        mut outputs: SimSensorOutputs<'_>,
    ) -> Result<(), StageError> {
        let t = tick.time();
        if t >= self.scenario.duration_s {
            tick.request_stop();
        }
        // (`chain_sim_sensor`: joints of another arm count as none)
        let q = inputs
            .joints
            .latest()
            .and_then(|joints| arm::joints(&self.arm, joints))
            .unwrap_or(self.start_joints);
        // Position and sensor orientation from one FK (the orientation as
        // `ArmGeometry::sensor_orientation` gives it).
        let (p, sensor) = self.arm.wrist(&q);
        let v = self
            .last_wrist
            .map_or(Vector3::zeros(), |last| (p - last) / tick.dt());
        self.last_wrist = Some(p);
        let mut f = self.scenario.push_force(t)
            + self
                .world
                .contact_force(&self.scenario, &p, &v, t, tick.dt());
        self.say_bottles(tick);
        if self.scenario.noise_n > 0.0 {
            let n = self.scenario.noise_n;
            f += Vector3::new(
                self.gaussian() * n,
                self.gaussian() * n,
                self.gaussian() * n,
            );
        }
        let fault = self.scenario.fault_at(t);
        if fault != Some(FaultKind::Stuck) {
            self.stuck = None;
        }
        let fsc = self.config.full_scale_counts;
        let mut msg = RawCounts {
            counts: self.counts_at(&f, &sensor),
            ..Default::default()
        };
        if msg.counts.iter().any(|c| c.abs() >= fsc) {
            msg.status |= RawCounts::STATUS_SATURATED;
        }
        match fault {
            Some(FaultKind::Dropout) => return Ok(()),
            Some(FaultKind::NotANumber) => msg.status |= RawCounts::STATUS_INVALID,
            Some(FaultKind::Saturation) => {
                msg.counts = [fsc; 6];
                msg.status |= RawCounts::STATUS_SATURATED;
            }
            Some(FaultKind::Stuck) => {
                let frozen = *self.stuck.get_or_insert(RawCounts {
                    sample: self.sample,
                    ..msg
                });
                outputs.counts.put(frozen);
                return Ok(());
            }
            None => {}
        }
        self.sample = self.sample.wrapping_add(1);
        msg.sample = self.sample;
        outputs.counts.put(msg);
        Ok(())
    }
}

#[cfg(not(feature = "chain"))]
pliant_sdk::export_stage!(SimFtSensor, "sim_ft_sensor");
#[cfg(feature = "chain")]
pliant_sdk::export_stage!(SimFtSensor, "chain_sim_sensor");

#[cfg(all(test, not(feature = "chain")))]
mod tests {
    use super::*;
    use pliant_sdk::testing::TestStage;

    fn scenario(dir: &str, body: &str) -> String {
        let path =
            std::env::temp_dir().join(format!("pliant-sensor-{dir}-{}.ron", std::process::id()));
        std::fs::write(&path, body).unwrap();
        path.to_string_lossy().into_owned()
    }

    #[test]
    fn counts_are_the_inverse_of_the_calibration_gains() {
        let path = scenario(
            "push",
            "Scenario(start: (0.0, 0.0, -0.518), duration_s: 1.0, pushes: [Constant(start_s: 0.0, duration_s: 1.0, force: (1.0, -2.0, 3.0))])",
        );
        let mut t = TestStage::<SimFtSensor>::new_in(
            &format!("(scenario: {path:?})"),
            pliant_arm::thesis_context(),
        )
        .unwrap();
        t.step().unwrap();
        let c = t.output::<RawCounts>("counts").unwrap();
        // counts = Rᵀ·F / gain: multiplied back by the gains, the vector is F rotated into the
        // sensor frame, so it keeps F's length (14 N² → 3.742 N), whatever the wrist orientation.
        let g = THESIS_FORCE_GAINS_N_PER_COUNT;
        let back: f64 = (0..3)
            .map(|k| (c.counts[k] as f64 * g[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            (back - 14f64.sqrt()).abs() < 0.02,
            "{back} N for {} N",
            14f64.sqrt()
        );
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn obstacles_are_felt_and_faults_are_scripted_and_the_scenario_ends() {
        let path = scenario(
            "faults",
            "Scenario(start: (0.3, -0.1, -0.1), duration_s: 0.005, obstacles: [Sphere(center: (0.3, -0.1, -0.12), radius: 0.03, stiffness: 1000.0, damping: 0.0)], faults: [(kind: Dropout, start_s: 0.002, duration_s: 0.001), (kind: NotANumber, start_s: 0.003, duration_s: 0.001)])",
        );
        let mut t = TestStage::<SimFtSensor>::new_in(
            &format!("(scenario: {path:?})"),
            pliant_arm::thesis_context(),
        )
        .unwrap();
        t.step().unwrap(); // t = 1 ms: inside the sphere by 1 cm → 10 N
        let c = t.output::<RawCounts>("counts").unwrap();
        assert!(
            c.counts.iter().take(3).map(|v| v.abs()).max().unwrap() > 500,
            "{c:?}"
        );
        t.step().unwrap(); // 2 ms: dropout
        assert!(t.output::<RawCounts>("counts").is_none());
        t.step().unwrap(); // 3 ms: invalid
        assert!(t.output::<RawCounts>("counts").unwrap().status & RawCounts::STATUS_INVALID != 0);
        for _ in 0..2 {
            t.step().unwrap();
        }
        assert!(
            t.stop_requested(),
            "the sensor ends the run when the scenario ends"
        );
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn a_missing_scenario_is_a_clear_error() {
        let e = TestStage::<SimFtSensor>::new_in(
            "(scenario: \"nowhere.ron\")",
            pliant_arm::thesis_context(),
        )
        .err()
        .unwrap();
        assert!(e.contains("cannot read scenario `nowhere.ron`"), "{e}");
    }
}

#[cfg(all(test, feature = "chain"))]
mod chain_tests {
    use super::*;
    use pliant_sdk::ArmJointState;
    use pliant_sdk::testing::TestStage;

    const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

    fn sensor(scenario_text: &str, name: &str) -> (TestStage<SimFtSensor>, std::path::PathBuf) {
        let path = std::env::temp_dir().join(format!(
            "pliant-chain-sensor-{name}-{}.ron",
            std::process::id()
        ));
        std::fs::write(&path, scenario_text).unwrap();
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/ur5e.urdf");
        let t = TestStage::<SimFtSensor>::new(&format!(
            "(scenario: {path:?}, urdf: {urdf:?}, sensor_link: \"flange\", start: {HOME:?})"
        ))
        .unwrap();
        (t, path)
    }

    #[test]
    fn on_the_ur5e_an_obstacle_at_the_flange_is_felt_along_its_normal_in_the_sensor_frame() {
        // The flange at the start joints, found by the chain: a sphere 1 cm into it from +z.
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/ur5e.urdf");
        let arm = pliant_arm::ChainArm::new(
            pliant_arm::chain::Chain::load(urdf, Some("flange")).unwrap(),
        );
        let (p, r) = arm.wrist(&pliant_arm::ArmJoints::of(&HOME));
        let centre = p + Vector3::new(0.0, 0.0, 0.04);
        let (mut t, path) = sensor(
            &format!(
                "Scenario(start: ({}, {}, {}), duration_s: 1.0, obstacles: [Sphere(center: ({}, {}, {}), radius: 0.05, stiffness: 1000.0, damping: 0.0)])",
                p.x, p.y, p.z, centre.x, centre.y, centre.z
            ),
            "sphere",
        );
        let mut joints = ArmJointState::default();
        joints.position[..6].copy_from_slice(&HOME);
        joints.count = 6;
        t.set_input("joints", joints);
        t.step().unwrap();
        let c = t.output::<RawCounts>("counts").unwrap();
        let g = THESIS_FORCE_GAINS_N_PER_COUNT;
        let f_sensor = Vector3::new(
            c.counts[0] as f64 * g[0],
            c.counts[1] as f64 * g[1],
            c.counts[2] as f64 * g[2],
        );
        // 1 cm into a 1000 N/m sphere: 10 N pushing the flange down (−z, base frame).
        let f_base = r * f_sensor;
        assert!(
            (f_base - Vector3::new(0.0, 0.0, -10.0)).norm() < 0.1,
            "{f_base:?}"
        );
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn a_start_that_does_not_fit_the_arm_is_refused() {
        let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../robots/ur5e.urdf");
        let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scenarios/detour_1.ron");
        let e = TestStage::<SimFtSensor>::create(&format!(
            "(scenario: {scenario:?}, urdf: {urdf:?}, start: [0.0])"
        ))
        .err()
        .expect("refused");
        assert!(e.contains("`start` has 1 joints"), "{e}");
    }
}
