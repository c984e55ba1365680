// The stage both builds share; `BUILD` is the constant a rebuild changes.

use pliant_sdk::{Probe, Stage, StageError, Tick, inputs, outputs, parse_config};

inputs! {
    /// The signal to pass on.
    pub struct RebuiltInputs { input: Probe }
}
outputs! {
    /// The signal, its first value replaced by this build's constant.
    pub struct RebuiltOutputs { output: Probe }
}

/// The stage.
pub struct Rebuilt;

impl Stage for Rebuilt {
    type Inputs<'a> = RebuiltInputs<'a>;
    type Outputs<'a> = RebuiltOutputs<'a>;

    fn create(config: &str, _context: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
        let () = parse_config(config)?;
        Ok(Rebuilt)
    }

    fn start(&mut self, _tick: &Tick) -> Result<(), StageError> {
        eprintln!("rebuilt_probe: build {BUILD} started");
        Ok(())
    }

    fn step(
        &mut self,
        _tick: &mut Tick,
        inputs: RebuiltInputs<'_>,
        mut outputs: RebuiltOutputs<'_>,
    ) -> Result<(), StageError> {
        if let Some(input) = inputs.input.fresh() {
            let out = outputs.output.get_mut();
            out.value = input.value;
            out.value[0] = BUILD;
        }
        Ok(())
    }
}

pliant_sdk::export_stage!(Rebuilt, "rebuilt_probe");
