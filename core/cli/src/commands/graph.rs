//! `pliant graph`: the wiring of a pipeline as DOT or Mermaid.

use pliant_runtime::plugin::PluginSearch;

use crate::args::PipelineArg;
use crate::error::{CliError, Done};

/// `pliant graph`.
#[derive(clap::Args)]
pub struct GraphArgs {
    #[command(flatten)]
    pub pipeline: PipelineArg,
    /// Output format.
    #[arg(long, value_enum, default_value_t = GraphFormat::Dot)]
    pub format: GraphFormat,
}

/// How the graph is written.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum GraphFormat {
    /// Graphviz.
    Dot,
    /// Mermaid (renders in GitHub's Markdown).
    Mermaid,
}

pub fn run(a: &GraphArgs) -> Result<Done, CliError> {
    let plan = pliant_runtime::config::PipelineFile::load(&a.pipeline.file)
        .and_then(|f| pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env()))?;
    let mut out = String::new();
    match a.format {
        GraphFormat::Dot => {
            out.push_str(&format!(
                "digraph \"{}\" {{\n  rankdir=LR;\n  node [shape=box];\n",
                plan.file.config.name
            ));
            for s in &plan.stages {
                out.push_str(&format!(
                    "  \"{}\" [label=\"{}\\n({})\"];\n",
                    s.name, s.name, s.plugin.name
                ));
            }
            for s in &plan.stages {
                for (w, p) in s.inputs.iter().zip(&s.plugin.inputs) {
                    let style = if w.feedback {
                        ", style=dashed, constraint=false"
                    } else {
                        ""
                    };
                    out.push_str(&format!(
                        "  \"{}\" -> \"{}\" [label=\"{}→{}\\n{}\"{style}];\n",
                        w.source_stage,
                        s.name,
                        w.source_port,
                        w.port,
                        p.type_label()
                    ));
                }
            }
            out.push_str("}\n");
        }
        GraphFormat::Mermaid => {
            out.push_str("flowchart LR\n");
            for s in &plan.stages {
                out.push_str(&format!(
                    "  {}[\"{}<br/>({})\"]\n",
                    s.name, s.name, s.plugin.name
                ));
            }
            for s in &plan.stages {
                for (w, p) in s.inputs.iter().zip(&s.plugin.inputs) {
                    let arrow = if w.feedback { "-.->" } else { "-->" };
                    out.push_str(&format!(
                        "  {} {arrow}|\"{}→{} ({})\"| {}\n",
                        w.source_stage,
                        w.source_port,
                        w.port,
                        p.type_label(),
                        s.name
                    ));
                }
            }
        }
    }
    Ok(Done::Said(out))
}
