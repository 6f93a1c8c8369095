//! The fixed external camera: offscreen RGB frames on Mesa's software EGL device.
//!
//! Shadows and multisampling are off in the scene (`<quality shadowsize="0" offsamples="0"/>`):
//! on a CPU they cost tens of milliseconds per frame, the rest costs about one. mujoco-rs flips
//! OpenGL's bottom-up rows, so frames come out upright (row 0 = top).
//!
//! A process's cameras take turns at GL: creating, rendering and dropping each hold one
//! process-wide lock. A process of this crate's binaries has one camera, so the lock is never
//! contended there; the test harness and a Gym user may put several on threads side by side,
//! and Debian's Mesa 22.3 software rasterizer is not safe for that: this crate's tests died
//! with two test threads inside `mjr_readPixels` at once, one of them faulting in
//! `swrast_dri.so`.

use std::mem::ManuallyDrop;
use std::sync::{Mutex, MutexGuard, PoisonError};

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::sim::{Sim, SimError};

type Result<T, E = SimError> = std::result::Result<T, E>;

/// Resolutions a frame can have (the controller's list, see `geeco::msg::SUPPORTED_RES`; all
/// of them fit the wire format's `MAX_RES`).
pub fn check_res(res: usize) -> Result<usize> {
    if geeco::msg::SUPPORTED_RES.contains(&(res as u16)) {
        Ok(res)
    } else {
        Err(SimError::Resolution(res))
    }
}

/// The turn at GL of one camera of this process (see the module's note).
static GL_TURN: Mutex<()> = Mutex::new(());

fn gl_turn() -> MutexGuard<'static, ()> {
    // A panic while rendering leaves no GL state half-changed that the next turn depends on.
    GL_TURN.lock().unwrap_or_else(PoisonError::into_inner)
}

/// An offscreen renderer bound to `external_camera_1`.
pub struct Camera {
    /// Dropped in `Drop`, during a GL turn.
    renderer: ManuallyDrop<MjRenderer>,
    res: usize,
}

impl Drop for Camera {
    fn drop(&mut self) {
        let _turn = gl_turn();
        // SAFETY: the renderer is dropped once, here, and not used after.
        unsafe { ManuallyDrop::drop(&mut self.renderer) }
    }
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("res", &self.res)
            .finish_non_exhaustive()
    }
}

impl Camera {
    /// Opens the GL context and uploads the scene's textures. Allocates; once per process.
    pub fn new(sim: &Sim, res: usize) -> Result<Self> {
        let res = check_res(res)?;
        let model = sim.model();
        let cam = model
            .name_to_id(MjtObjBase::mjOBJ_CAMERA, "external_camera_1")
            .ok_or_else(|| SimError::MissingName {
                scenario: sim.scenario().name(),
                kind: "camera",
                name: "external_camera_1".into(),
            })?;
        let _turn = gl_turn();
        let renderer = MjRenderer::builder()
            .width(res as u32)
            .height(res as u32)
            .rgb(true)
            .depth(false)
            .num_visual_internal_geom(0)
            .camera(MjvCamera::new_fixed(cam))
            .build(model)?;
        Ok(Self {
            renderer: ManuallyDrop::new(renderer),
            res,
        })
    }

    pub fn res(&self) -> usize {
        self.res
    }

    /// Renders the current state; returns `res * res * 3` bytes, RGB, row 0 = top.
    pub fn render(&mut self, sim: &mut Sim) -> Result<&[u8]> {
        {
            let _turn = gl_turn();
            self.renderer.sync_data(sim.data_mut())?;
            self.renderer.render()?;
        }
        Ok(self
            .renderer
            .rgb_flat()
            .expect("RGB rendering is enabled at construction"))
    }
}
