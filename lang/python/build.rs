//! Links the interpreter PyO3 found (PYO3_PYTHON, else `python3`) with an rpath to its
//! library folder, so the plugin finds libpython wherever that Python lives, and tells the
//! plugin the library's name (it is made global before the interpreter starts, so Python's
//! own C extensions such as ctypes resolve against it).
fn main() {
    let config = pyo3_build_config::get();
    if let Some(dir) = &config.lib_dir {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    let version = config.version;
    println!(
        "cargo:rustc-env=PLIANT_LIBPYTHON=libpython{}.{}.so.1.0",
        version.major, version.minor
    );
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}
