// Shared by hil_sim/build.rs and hil_sim/gym/build.rs (through `include!`): where the MuJoCo
// shared library lies, for the runtime search path (rpath) each adds to what it links.

/// `MUJOCO_DYNAMIC_LINK_DIR` (set in `.cargo/config.toml` to the copy that
/// `scripts/setup_mujoco.sh` installs), else `.mujoco/lib` under the repository root, which is
/// `to_root` above the crate's manifest.
fn mujoco_lib_dir(to_root: &str) -> std::path::PathBuf {
    use std::path::PathBuf;
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let dir = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(
                std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
            )
            .join(to_root)
            .join(".mujoco/lib")
        });
    dir.canonicalize().unwrap_or(dir)
}
