// Copper needs LOG_INDEX_DIR (its string index for logs) and the feature list at build time.
fn main() {
    cu29_build::setup();
}
