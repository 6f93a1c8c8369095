//! Adds a runtime search path (rpath) to the MuJoCo shared library, so `hil_sim` and its tests
//! run without `LD_LIBRARY_PATH`. mujoco-rs links `libmujoco.so` from `MUJOCO_DYNAMIC_LINK_DIR`
//! (set in `.cargo/config.toml` to the copy that `scripts/setup_mujoco.sh` installs) but does not
//! tell the dynamic loader where to find it at run time.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let dir = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(
                std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
            )
            .join("../.mujoco/lib")
        });
    let dir = dir.canonicalize().unwrap_or(dir);
    if !dir.join("libmujoco.so").exists() {
        println!(
            "cargo:warning=libmujoco.so not found in {}: run scripts/setup_mujoco.sh",
            dir.display()
        );
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
}
