//! The fixed external camera: offscreen RGB frames on Mesa's software EGL device.
//!
//! Shadows and multisampling are off in the scene (`<quality shadowsize="0" offsamples="0"/>`):
//! on a CPU they cost tens of milliseconds per frame, the rest costs about one. mujoco-rs flips
//! OpenGL's bottom-up rows, so frames come out upright (row 0 = top).

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

use crate::geometry::MAX_RES;
use crate::sim::{Sim, SimError};

type Result<T, E = SimError> = std::result::Result<T, E>;

/// Resolutions a frame can have (the controller's list, see `geeco::msg::SUPPORTED_RES`).
pub fn check_res(res: usize) -> Result<usize> {
    if res <= MAX_RES && geeco::msg::SUPPORTED_RES.contains(&(res as u16)) {
        Ok(res)
    } else {
        Err(SimError::Resolution(res))
    }
}

/// An offscreen renderer bound to `external_camera_1`.
pub struct Camera {
    renderer: MjRenderer,
    res: usize,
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
        let renderer = MjRenderer::builder()
            .width(res as u32)
            .height(res as u32)
            .rgb(true)
            .depth(false)
            .num_visual_internal_geom(0)
            .camera(MjvCamera::new_fixed(cam))
            .build(model)?;
        Ok(Self { renderer, res })
    }

    pub fn res(&self) -> usize {
        self.res
    }

    /// Renders the current state; returns `res * res * 3` bytes, RGB, row 0 = top.
    pub fn render(&mut self, sim: &mut Sim) -> Result<&[u8]> {
        self.renderer.sync_data(sim.data_mut())?;
        self.renderer.render()?;
        Ok(self
            .renderer
            .rgb_flat()
            .expect("RGB rendering is enabled at construction"))
    }
}
