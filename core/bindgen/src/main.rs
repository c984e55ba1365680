//! `cargo run -p pliant-bindgen`: writes core/sdk/include/pliant.h and
//! core/sdk/python/pliant/messages.py from the SDK (see the library's documentation);
//! `--check` only says whether both files are current.

fn main() -> std::process::ExitCode {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let check = std::env::args().any(|a| a == "--check");
    let mut failed = false;
    for (path, text) in [
        (pliant_bindgen::HEADER_PATH, pliant_bindgen::generate()),
        (
            pliant_bindgen::PYTHON_PATH,
            pliant_bindgen::generate_python(),
        ),
    ] {
        let file = root.join(path);
        let current = std::fs::read_to_string(&file).is_ok_and(|t| t == text);
        if check {
            if !current {
                eprintln!(
                    "{path} is not what the SDK generates: run `cargo run -p pliant-bindgen` and commit it"
                );
                failed = true;
            }
            continue;
        }
        let written = file
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|()| std::fs::write(&file, text));
        match written {
            Ok(()) => println!("wrote {path}"),
            Err(e) => {
                eprintln!("cannot write {}: {e}", file.display());
                failed = true;
            }
        }
    }
    if failed {
        std::process::ExitCode::FAILURE
    } else {
        std::process::ExitCode::SUCCESS
    }
}
