//! Adds a runtime search path (rpath) to the MuJoCo shared library, so `hil_sim` and its tests
//! run without `LD_LIBRARY_PATH`: mujoco-rs links `libmujoco.so` but does not tell the dynamic
//! loader where to find it at run time.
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
}
