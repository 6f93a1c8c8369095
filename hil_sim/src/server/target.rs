//! The target image of an episode: the last frame of the expert's demonstration of the same
//! episode, rendered in a side copy of the simulation (the served one is untouched), exactly as
//! the recorder stores it (frame 99 of 100), since the controller was trained on those. The
//! expert holds still when done (`PushFinish::Hold`), as when every held-out task's target
//! was first made: the tasks stay the same whatever a model was trained on.

use crate::camera::Camera;
use crate::episode::{run_expert, RECORD_STEPS};
use crate::expert::PushFinish;
use crate::layout::EpisodeSpec;
use crate::noise::ActionNoise;
use crate::sim::{Sim, SimError};

pub fn target_image(
    side: &mut Sim,
    cam: &mut Camera,
    spec: &EpisodeSpec,
) -> Result<Vec<u8>, SimError> {
    let mut frame = Vec::new();
    run_expert(
        side,
        spec,
        RECORD_STEPS,
        ActionNoise::NONE,
        PushFinish::Hold,
        |sim, step, _, _| {
            if step + 1 == RECORD_STEPS {
                frame = cam.render(sim)?.to_vec();
            }
            Ok::<(), SimError>(())
        },
    )?;
    Ok(frame)
}
