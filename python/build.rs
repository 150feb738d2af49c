//! Puts libtorch's directory (the venv's torch wheel, found by torch-sys)
//! into the module's rpath: the reconstructed map's detector runs on it,
//! and the module then loads without LD_LIBRARY_PATH or `import torch`.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
