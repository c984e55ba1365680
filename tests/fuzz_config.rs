//! The config path (read → parse → check → plan → create) under mutation: no input panics,
//! and every error a user gets says where in which file it is.
//!
//! Seeds are the default pipeline and every golden file; each case mutates one of them (cut,
//! insert, duplicate, swap in a RON-significant token, a NaN, an infinity, a huge number, a
//! multi-byte or control character). CI runs `PROPTEST_CASES` cases (default 256); the long
//! run documented in docs/results/fuzz-config.md is
//! `PROPTEST_CASES=1000000 cargo test --release --test fuzz_config`.

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

use pliant_runtime::config::PipelineFile;
use pliant_runtime::graph::Plan;
use pliant_runtime::plugin::PluginSearch;
use pliant_tests::workspace_root;

/// The texts mutations start from.
fn seeds() -> Vec<String> {
    let root = workspace_root();
    let mut out = vec![std::fs::read_to_string(root.join("pipeline.ron")).unwrap()];
    for p in pliant_tests::golden_config_files() {
        if let Ok(t) = std::fs::read_to_string(p) {
            out.push(t);
        }
    }
    out
}

/// Pieces a mutation inserts: the tokens RON's grammar turns on, and the values that broke
/// earlier versions (NaN, infinities, huge numbers, multi-byte and control characters).
const PIECES: &[&str] = &[
    "(",
    ")",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    "\"",
    "'",
    "//",
    "/*",
    "*/",
    "Some(",
    "None",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "0",
    "-0.0",
    "18446744073709551616",
    "é",
    "\u{b}",
    "\u{0}",
    "\u{feff}",
    "${",
    "${scenario}",
    "}",
    "Stage(",
    "Group(",
    "r#\"",
    "\\",
    "\n",
    " ",
    "true",
    "false",
    "plugin:",
    "inputs:",
    "feedback:",
    "injectable:",
    "limits:",
    "robot:",
    "Some(\"robots/thesis_arm.ron\")",
    "config:",
    "rate_hz:",
];

#[derive(Debug, Clone)]
enum Mutation {
    Cut { at: usize, len: usize },
    Insert { at: usize, piece: usize },
    Duplicate { at: usize, len: usize },
    Replace { at: usize, len: usize, piece: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1usize..40).prop_map(|(at, len)| Mutation::Cut { at, len }),
        (any::<usize>(), 0..PIECES.len()).prop_map(|(at, piece)| Mutation::Insert { at, piece }),
        (any::<usize>(), 1usize..200).prop_map(|(at, len)| Mutation::Duplicate { at, len }),
        (any::<usize>(), 1usize..8, 0..PIECES.len())
            .prop_map(|(at, len, piece)| Mutation::Replace { at, len, piece }),
    ]
}

/// The char boundary at or before `at` (mod the length).
fn boundary(text: &str, at: usize) -> usize {
    let mut k = if text.is_empty() {
        0
    } else {
        at % (text.len() + 1)
    };
    while !text.is_char_boundary(k) {
        k -= 1;
    }
    k
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut t = text.to_string();
    match *m {
        Mutation::Cut { at, len } => {
            let a = boundary(&t, at);
            let b = boundary(&t, a + len.min(t.len() - a));
            t.replace_range(a..b.max(a), "");
        }
        Mutation::Insert { at, piece } => {
            let a = boundary(&t, at);
            t.insert_str(a, PIECES[piece]);
        }
        Mutation::Duplicate { at, len } => {
            let a = boundary(&t, at);
            let b = boundary(&t, a + len.min(t.len() - a)).max(a);
            let seg = t[a..b].to_string();
            t.insert_str(b, &seg);
        }
        Mutation::Replace { at, len, piece } => {
            let a = boundary(&t, at);
            let b = boundary(&t, a + len.min(t.len() - a)).max(a);
            t.replace_range(a..b, PIECES[piece]);
        }
    }
    t
}

/// Reads, checks, plans and creates `text` as `pliant check` does: Ok(true) if it is accepted,
/// Ok(false) if refused with located errors, Err(message) if a diagnostic has no location.
fn check_text(text: String, search: &PluginSearch) -> Result<bool, String> {
    let result = PipelineFile::parse("fuzzed.ron", text)
        .and_then(|file| Plan::build(file, search))
        .and_then(|plan| plan.instantiate().map(drop));
    match result {
        Ok(()) => Ok(true),
        Err(d) => match d.0.iter().find(|x| x.location.is_none()) {
            Some(unlocated) => Err(format!(
                "an error without a location: {}",
                unlocated.message
            )),
            None => Ok(false),
        },
    }
}

#[test]
fn mutated_pipeline_files_never_panic_and_every_error_is_located() {
    // Paths in the seeds (scenarios, the robot file) are relative to the repository's root.
    std::env::set_current_dir(workspace_root()).unwrap();
    let seeds = seeds();
    let search = PluginSearch::from_env();
    // The unmutated default pipeline checks clean: the plugins of this build are there, so the
    // mutations reach the plan and the stages' create, not only the parser.
    assert_eq!(
        check_text(seeds[0].clone(), &search),
        Ok(true),
        "build the workspace first"
    );
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = (0..seeds.len(), proptest::collection::vec(mutation(), 1..4));
    let (accepted, refused) = (std::cell::Cell::new(0u64), std::cell::Cell::new(0u64));
    let result = runner.run(&strategy, |(seed, mutations)| {
        let text = mutations
            .iter()
            .fold(seeds[seed].clone(), |t, m| apply(&t, m));
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            check_text(text.clone(), &search)
        }));
        match outcome {
            Err(_) => Err(TestCaseError::fail(format!("panicked on:\n{text}"))),
            Ok(Err(why)) => Err(TestCaseError::fail(format!("{why}\non:\n{text}"))),
            Ok(Ok(true)) => {
                accepted.set(accepted.get() + 1);
                Ok(())
            }
            Ok(Ok(false)) => {
                refused.set(refused.get() + 1);
                Ok(())
            }
        }
    });
    eprintln!(
        "{} mutated pipeline files checked: {} accepted, {} refused with located errors",
        accepted.get() + refused.get(),
        accepted.get(),
        refused.get()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}
