//! Adds a runtime search path (rpath) to the MuJoCo shared library, so `hil_sim` and its tests
//! run without `LD_LIBRARY_PATH`: mujoco-rs links `libmujoco.so` but does not tell the dynamic
//! loader where to find it at run time.
//!
//! The copy the build saw comes first. Two `$ORIGIN`-relative entries follow, for the same
//! checkout's `.mujoco/lib` seen from `target/<profile>/` (binaries) and from
//! `target/<profile>/deps/` (test binaries): a checkout that is moved, or whose `target/` was
//! last linked from another checkout sharing it, still finds its own copy.
include!("mujoco_lib_dir.rs");

fn main() {
    let dir = mujoco_lib_dir("..");
    if !dir.join("libmujoco.so").exists() {
        println!(
            "cargo:warning=libmujoco.so not found in {}: run scripts/setup_mujoco.sh",
            dir.display()
        );
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    for up in ["../..", "../../.."] {
        println!("cargo:rustc-link-arg=-Wl,-rpath,$ORIGIN/{up}/.mujoco/lib");
    }
}
