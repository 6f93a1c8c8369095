//! The error of a `hil_sim` command. Each area has its own error type (scene and renderer,
//! noise settings, dataset files, written artefacts, recording, serving, evaluation); they meet
//! here, in the commands that use several areas at once.

use crate::dataset::DatasetError;
use crate::eval::EvalError;
use crate::noise::NoiseError;
use crate::output::OutputError;
use crate::recorder::RecordError;
use crate::server::ServeError;
use crate::sim::SimError;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Noise(#[from] NoiseError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error(transparent)]
    PushFinish(#[from] crate::expert::PushFinishError),
}
