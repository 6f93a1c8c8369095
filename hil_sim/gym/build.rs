//! The runtime search path (rpath) to the MuJoCo shared library, as hil_sim's build.rs adds to
//! hil_sim's own binaries: a dependency's link arguments do not reach this cdylib, so without
//! it `import geeco_gym` would need `LD_LIBRARY_PATH`.
include!("../mujoco_lib_dir.rs");

fn main() {
    let dir = mujoco_lib_dir("../..");
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,{}", dir.display());
}
