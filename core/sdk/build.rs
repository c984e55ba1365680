fn main() {
    // The target triple the SDK (and so the plugin) is compiled for, recorded in the header.
    let target = std::env::var("TARGET").unwrap_or_else(|_| "unknown".into());
    println!("cargo:rustc-env=PLIANT_SDK_TARGET={target}");
}
