//! Whether a plugin may take a stage's place: the same ports with the same types, in any
//! order. Pure: the server asks it before anything is created.

use crate::plugin::{self, Plugin};

/// How the ports of a new plugin map onto the stage's: for each new input (output), the
/// index of the old port of the same name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortMapping {
    /// New input `k` is old input `inputs[k]`.
    pub inputs: Vec<usize>,
    /// New output `k` is old output `outputs[k]`.
    pub outputs: Vec<usize>,
}

/// Checks that `new` has the same ports with the same types as `old` (in any order); the
/// error lists every difference.
pub fn port_mapping(old: &Plugin, new: &Plugin) -> Result<PortMapping, String> {
    fn side(
        what: &str,
        old: &[plugin::PortInfo],
        new: &[plugin::PortInfo],
        diffs: &mut Vec<String>,
    ) -> Vec<usize> {
        let mut map = Vec::new();
        for p in new {
            match old.iter().position(|o| o.name == p.name) {
                Some(k) if old[k].type_id == p.type_id => map.push(k),
                Some(k) => diffs.push(format!(
                    "{what} `{}` carries {} but the stage's carries {}",
                    p.name,
                    p.type_label(),
                    old[k].type_label()
                )),
                None => diffs.push(format!(
                    "{what} `{}` ({}) is not a port of the stage",
                    p.name,
                    p.type_label()
                )),
            }
        }
        for o in old {
            if !new.iter().any(|p| p.name == o.name) {
                diffs.push(format!(
                    "{what} `{}` ({}) is missing",
                    o.name,
                    o.type_label()
                ));
            }
        }
        map
    }
    let mut diffs = Vec::new();
    let inputs = side("input", &old.inputs, &new.inputs, &mut diffs);
    let outputs = side("output", &old.outputs, &new.outputs, &mut diffs);
    if diffs.is_empty() {
        Ok(PortMapping { inputs, outputs })
    } else {
        Err(format!(
            "plugin {} does not have the ports of {}: {}",
            new.name,
            old.name,
            diffs.join("; ")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_sdk::{Probe, Stage, StageError, Tick, Twist, Wrench, inputs, outputs};

    inputs! { pub struct AB { a: Wrench, b: Twist } }
    inputs! { pub struct BA { b: Twist, a: Wrench } }
    inputs! { pub struct AC { a: Probe, c: Twist } }
    outputs! { pub struct Out { out: Probe } }

    /// A stage with inputs `I` and output `out`; never stepped here.
    struct Ports<I>(core::marker::PhantomData<I>);
    macro_rules! ports_stage {
        ($inputs:ident) => {
            impl Stage for Ports<$inputs<'static>> {
                type Inputs<'a> = $inputs<'a>;
                type Outputs<'a> = Out<'a>;
                fn create(_: &str, _: &pliant_sdk::Context<'_>) -> Result<Self, StageError> {
                    Ok(Ports(core::marker::PhantomData))
                }
                fn step(
                    &mut self,
                    _: &mut Tick,
                    _: $inputs<'_>,
                    _: Out<'_>,
                ) -> Result<(), StageError> {
                    Ok(())
                }
            }
        };
    }
    ports_stage!(AB);
    ports_stage!(BA);
    ports_stage!(AC);

    fn plugin<S: Stage>(name: &'static str) -> Plugin {
        Plugin::from_static(pliant_sdk::__glue::static_header::<S>(name, "0")).expect("valid")
    }

    #[test]
    fn the_same_ports_in_another_order_map_by_name() {
        let old = plugin::<Ports<AB<'static>>>("old");
        let new = plugin::<Ports<BA<'static>>>("new");
        assert_eq!(
            port_mapping(&old, &new),
            Ok(PortMapping {
                inputs: vec![1, 0],
                outputs: vec![0]
            })
        );
        assert_eq!(
            port_mapping(&old, &old),
            Ok(PortMapping {
                inputs: vec![0, 1],
                outputs: vec![0]
            })
        );
    }

    #[test]
    fn every_difference_is_named() {
        let old = plugin::<Ports<AB<'static>>>("old");
        let new = plugin::<Ports<AC<'static>>>("new");
        let e = port_mapping(&old, &new).unwrap_err();
        assert!(
            e.starts_with("plugin new does not have the ports of old: "),
            "{e}"
        );
        assert!(
            e.contains("input `a` carries Probe but the stage's carries Wrench"),
            "{e}"
        );
        assert!(
            e.contains("input `c` (Twist) is not a port of the stage"),
            "{e}"
        );
        assert!(e.contains("input `b` (Twist) is missing"), "{e}");
        assert!(!e.contains("output"), "{e}");
    }
}
