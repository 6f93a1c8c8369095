//! The runtime search path (rpath) to the MuJoCo shared library, as hil_sim's build.rs adds to
//! hil_sim's own binaries: a dependency's link arguments do not reach this cdylib, so without
//! it `import geeco_gym` would need `LD_LIBRARY_PATH`.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let dir = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(
                std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
            )
            .join("../../.mujoco/lib")
        });
    let dir = dir.canonicalize().unwrap_or(dir);
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,{}", dir.display());
}
