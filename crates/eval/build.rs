//! Puts libtorch's directory (found by torch-sys in the venv's torch wheel,
//! exported to direct dependents as DEP_TCH_LIBTORCH_LIB since its `links`
//! key is "tch") into the rpath of this crate's test binaries, so they start
//! without LD_LIBRARY_PATH (the detector's tests here link libtorch). The encode
//! and perception crates and the CLI have the same build script.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
