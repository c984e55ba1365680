//! `cargo run -p pliant-c-header`: writes core/sdk/include/pliant.h from the SDK (see the
//! library's documentation); `--check` only says whether the file is current.

fn main() -> std::process::ExitCode {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let path = root.join(pliant_c_header::HEADER_PATH);
    let header = pliant_c_header::generate();
    let current = std::fs::read_to_string(&path).is_ok_and(|t| t == header);
    if std::env::args().any(|a| a == "--check") {
        if current {
            return std::process::ExitCode::SUCCESS;
        }
        eprintln!(
            "{} is not what the SDK generates: run `cargo run -p pliant-c-header` and commit it",
            pliant_c_header::HEADER_PATH
        );
        return std::process::ExitCode::FAILURE;
    }
    if let Err(e) = std::fs::write(&path, header) {
        eprintln!("cannot write {}: {e}", path.display());
        return std::process::ExitCode::FAILURE;
    }
    println!("wrote {}", pliant_c_header::HEADER_PATH);
    std::process::ExitCode::SUCCESS
}
