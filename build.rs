//! Build script: lets the `trainer` binary (and tests, benches) find libtorch
//! at run time without `LD_LIBRARY_PATH`.
//!
//! torch-sys tells the crates that depend on it directly where libtorch's
//! libraries are (`DEP_TCH_LIBTORCH_LIB`, from its `links = "tch"`); we bake that folder into the
//! executables as an rpath.

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB")
        && !cfg!(target_os = "windows")
    {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
