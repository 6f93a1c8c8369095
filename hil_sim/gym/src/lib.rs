//! `geeco_gym._native`: one hil_sim episode at a time, for the Python `gymnasium.Env` in
//! `python/geeco_gym/env.py`.
//!
//! Nothing here decides anything about an episode; every step goes through hil_sim's own code,
//! the code `hil_sim eval` serves episodes with:
//!
//! - which episode: [`hil_sim::eval::trials::select`] (the trials of `eval --split S --seed X`);
//! - the goal image: [`hil_sim::server::target::target_image`] (the target eval sends: the last
//!   frame of the expert's demonstration, made in a side copy of the simulation);
//! - reset, command, physics: [`Sim::reset`], [`Action`], [`Sim::step`];
//! - success: [`MetricTracker`], updated on the reset state and after every command, as eval does;
//! - the expert's command: [`Expert::relabel`] (the relabelling expert of DAgger collection).
//!
//! The GIL is released while the simulation runs or renders.

use hil_sim::camera::{check_res, Camera};
use hil_sim::control::{Action, Gripper, ACTION_SCALE, CONTROL_DT};
use hil_sim::episode::{EVAL_STEPS, RECORD_STEPS};
use hil_sim::eval::trials::{select, SplitChoice};
use hil_sim::expert::Expert;
use hil_sim::layout::EpisodeSpec;
use hil_sim::metrics::MetricTracker;
use hil_sim::scenario::{kit, Kit, Scenario, Skill};
use hil_sim::server::target::target_image;
use hil_sim::sim::{Sim, SimError};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::Resolution(_) => PyValueError::new_err(e.to_string()),
        e => PyRuntimeError::new_err(e.to_string()),
    }
}

fn no_episode() -> PyErr {
    PyRuntimeError::new_err("no episode yet: call reset() first")
}

/// Moves a borrow of the (unsendable) simulation into a closure that runs without the GIL.
/// Sound because the closure runs on the calling thread and the object is `unsendable`: PyO3
/// refuses every other thread's access to it, and this thread is busy in the closure.
struct OnThisThread<T>(T);
// SAFETY: see above; the value never leaves the thread that holds the `&mut` borrow.
unsafe impl<T> Send for OnThisThread<T> {}
impl<T> OnThisThread<T> {
    fn get(self) -> T {
        self.0
    }
}

fn split_choice(name: &str) -> PyResult<SplitChoice> {
    [
        SplitChoice::Train,
        SplitChoice::Val,
        SplitChoice::Test,
        SplitChoice::Any,
    ]
    .into_iter()
    .find(|s| s.name() == name)
    .ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown split '{name}'; one of: train, val, test, any"
        ))
    })
}

/// The simulation state of one environment.
struct Core {
    sim: Sim,
    /// The side copy the target image is made in (the served simulation stays untouched).
    side: Sim,
    cam: Camera,
    episode: Option<Episode>,
}

/// The episode in progress.
struct Episode {
    spec: EpisodeSpec,
    target: Vec<u8>,
    metrics: MetricTracker,
    expert: Expert,
    steps: u32,
}

impl Core {
    fn reset(&mut self, spec: EpisodeSpec) -> Result<(), SimError> {
        let target = target_image(&mut self.side, &mut self.cam, &spec)?;
        self.sim.reset(&spec);
        let mut metrics = MetricTracker::default();
        metrics.update(&self.sim.truth());
        self.episode = Some(Episode {
            spec,
            target,
            metrics,
            expert: Expert::new(self.sim.kit()),
            steps: 0,
        });
        Ok(())
    }
}

/// One hil_sim scenario with its camera: reset to an episode, apply commands, observe.
#[pyclass(unsendable, module = "geeco_gym._native")]
pub struct NativeEnv {
    core: Core,
    scenario: Scenario,
}

#[pymethods]
impl NativeEnv {
    /// `scenario`: a hil_sim scenario name (`goal2cube2-pick`, ...); `res`: frame size in px;
    /// `view`: the camera view (`paper` or `workspace`).
    #[new]
    #[pyo3(signature = (scenario, res, view = "paper"))]
    fn new(scenario: &str, res: usize, view: &str) -> PyResult<Self> {
        let scenario = Scenario::from_name(scenario).ok_or_else(|| {
            PyValueError::new_err(
                hil_sim::scenario::parse_scenario(scenario).expect_err("not a scenario name"),
            )
        })?;
        let view = hil_sim::scenario::parse_view(view).map_err(PyValueError::new_err)?;
        let scene = Kit {
            view,
            ..kit(scenario)
        };
        // Built with the GIL held: the simulation and its GL context stay on this thread.
        let sim = Sim::with_kit(scenario, scene).map_err(sim_err)?;
        let side = Sim::with_kit(scenario, scene).map_err(sim_err)?;
        let cam = Camera::new(&sim, res).map_err(sim_err)?;
        let core = Core {
            sim,
            side,
            cam,
            episode: None,
        };
        Ok(Self { core, scenario })
    }

    #[getter]
    fn scenario(&self) -> &'static str {
        self.scenario.name()
    }

    #[getter]
    fn res(&self) -> usize {
        self.core.cam.res()
    }

    /// The camera view, `"paper"` or `"workspace"`.
    #[getter]
    fn view(&self) -> &'static str {
        self.core.sim.kit().view.name()
    }

    /// `"pick_place"` or `"push"`.
    #[getter]
    fn skill(&self) -> &'static str {
        match kit(self.scenario).skill {
            Skill::PickPlace => "pick_place",
            Skill::Push => "push",
        }
    }

    /// Starts trial `index` (0-based) of `hil_sim eval --split SPLIT --seed DATASET_SEED`.
    /// Returns (episode seed, task object, task goal, dataset index or None, layout group or
    /// None); the dataset fields are None for split `any`.
    #[allow(clippy::type_complexity)]
    fn reset(
        &mut self,
        py: Python<'_>,
        split: &str,
        dataset_seed: u64,
        index: u32,
    ) -> PyResult<(u64, usize, usize, Option<u64>, Option<u64>)> {
        let split = split_choice(split)?;
        let count = index
            .checked_add(1)
            .ok_or_else(|| PyValueError::new_err("index too large"))?;
        let trial = select(self.scenario, split, dataset_seed, count)
            .pop()
            .expect("select returns `count` trials");
        let spec = trial.spec;
        let out = (
            spec.seed,
            spec.task.object,
            spec.task.goal,
            trial.slot.map(|s| s.index),
            trial.slot.map(|s| s.group),
        );
        let core = OnThisThread(&mut self.core);
        py.detach(move || core.get().reset(spec).map_err(|e| e.to_string()))
            .map_err(PyRuntimeError::new_err)?;
        Ok(out)
    }

    /// Applies one command: `delta` in command units (clipped to [-1, 1] and scaled by
    /// ACTION_SCALE m by the control interface), `grip` in {-1 close, 0 no-op, 1 open}.
    fn step(&mut self, py: Python<'_>, delta: [f64; 3], grip: i32) -> PyResult<()> {
        if delta.iter().any(|d| !d.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "non-finite command {delta:?}"
            )));
        }
        let grip = Gripper::from_i32(grip)
            .ok_or_else(|| PyValueError::new_err(format!("gripper {grip} not in -1, 0, 1")))?;
        let action = Action::new(delta, grip);
        let core = OnThisThread(&mut self.core);
        py.detach(move || {
            let core = core.get();
            let ep = core.episode.as_mut().ok_or(())?;
            core.sim.step(&action);
            ep.metrics.update(&core.sim.truth());
            ep.steps += 1;
            Ok::<(), ()>(())
        })
        .map_err(|()| no_episode())
    }

    /// The camera frame of the current state: res * res * 3 bytes, RGB, row 0 = top.
    fn frame<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let core = OnThisThread(&mut self.core);
        let rgb = py
            .detach(move || {
                let core = core.get();
                core.cam
                    .render(&mut core.sim)
                    .map(<[u8]>::to_vec)
                    .map_err(|e| e.to_string())
            })
            .map_err(PyRuntimeError::new_err)?;
        Ok(PyBytes::new(py, &rgb))
    }

    /// The episode's target image (what eval sends in its Task), same layout as `frame`.
    fn goal_image<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let ep = self.core.episode.as_ref().ok_or_else(no_episode)?;
        Ok(PyBytes::new(py, &ep.target))
    }

    /// The seven arm joint angles (rad, f32), shoulder_pan .. wrist_roll.
    fn joints(&self) -> [f32; 7] {
        self.core.sim.joints()
    }

    /// The episode's metrics so far: (reach, pick, goal, final object-goal distance m, closest
    /// grip-site-object distance m, states evaluated). `goal` is place or push success judged
    /// on the current state, as eval judges the last one.
    fn metrics(&self) -> PyResult<(bool, bool, bool, f64, f64, u32)> {
        let ep = self.core.episode.as_ref().ok_or_else(no_episode)?;
        let r = ep.metrics.result();
        Ok((
            r.reach,
            r.pick,
            r.goal,
            r.final_obj_goal_dist,
            r.min_ee_obj_dist,
            r.evaluations,
        ))
    }

    /// Commands applied since the reset.
    fn steps(&self) -> PyResult<u32> {
        Ok(self.core.episode.as_ref().ok_or_else(no_episode)?.steps)
    }

    /// The relabelling expert's command for the current state, as sent (unclipped):
    /// ((dx, dy, dz), grip in {-1, 0, 1}).
    fn expert_action(&mut self) -> PyResult<([f64; 3], i32)> {
        let truth = self.core.sim.truth();
        let ep = self.core.episode.as_mut().ok_or_else(no_episode)?;
        let a = ep.expert.relabel(&truth);
        Ok((a.delta, a.grip as i32))
    }

    /// Ground truth of the current state (world frame, m): (grip site, task object, task goal,
    /// finger openings, the other task object where the scene has two).
    #[allow(clippy::type_complexity)]
    fn truth(&self) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 2], Option<[f64; 3]>) {
        let t = self.core.sim.truth();
        (t.ee, t.obj, t.goal, t.finger, t.other)
    }

    /// The episode seed of the current episode (its layout and task come from it).
    fn episode_seed(&self) -> PyResult<u64> {
        Ok(self.core.episode.as_ref().ok_or_else(no_episode)?.spec.seed)
    }
}

/// Every scenario as (CamelCase id stem, hil_sim name), e.g. ("Goal2Cube2Pick", "goal2cube2-pick").
#[pyfunction]
fn scenarios() -> Vec<(String, &'static str)> {
    Scenario::ALL
        .iter()
        .map(|s| (format!("{s:?}"), s.name()))
        .collect()
}

/// Frame sizes the camera supports.
#[pyfunction]
fn supported_res() -> Vec<usize> {
    (1..=hil_sim::geometry::MAX_RES)
        .filter(|&r| check_res(r).is_ok())
        .collect()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeEnv>()?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(supported_res, m)?)?;
    m.add("EVAL_STEPS", EVAL_STEPS)?;
    m.add("RECORD_STEPS", RECORD_STEPS)?;
    m.add("ACTION_SCALE", ACTION_SCALE)?;
    m.add("CONTROL_DT", CONTROL_DT)?;
    Ok(())
}
