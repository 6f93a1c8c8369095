//! The simulated robot and its table: reset to an episode, apply commands, report state.
//!
//! [`Sim`] owns the MuJoCo model and data of one scenario. `reset` places the episode's items,
//! poses the arm near its start pose by inverse kinematics and lets the mocap weld settle it;
//! `step` applies one command (docs/scene.md, Control interface) and runs 20 physics substeps.
//! Ground truth (grip site, object, goal, fingers) is exposed for labels and metrics only; the
//! controller sees frames and [`Sim::joints`].

use mujoco_rs::prelude::*;

use crate::control::{Action, DOWN_QUAT, SETTLE_STEPS, SUBSTEPS};
use crate::geometry::*;
use crate::layout::{EpisodeSpec, CLUTTER_POOL};
use crate::rng::{derive_seed, SplitMix64};
use crate::scenario::{kit, Backdrop, Kit, Scenario};
use crate::scene::{mjcf_with, parking_xy, PRISMA_STRIPES};

/// Why a scene, its renderer or a frame size could not be set up. The step path has no error
/// cases: commands are validated before they reach the simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("MuJoCo could not compile the {scenario} scene: {source:?}")]
    Model {
        scenario: &'static str,
        source: MjModelError,
    },
    #[error("the {scenario} scene lacks the {kind} named '{name}'")]
    MissingName {
        scenario: &'static str,
        kind: &'static str,
        name: String,
    },
    #[error("cannot open an offscreen renderer (EGL on Mesa; run scripts/setup_mujoco.sh): {0}")]
    Renderer(#[from] mujoco_rs::prelude::RendererError),
    #[error("resolution {0} px is not supported (one of 16, 64, 128, 256)")]
    Resolution(usize),
}

type Result<T, E = SimError> = std::result::Result<T, E>;

/// Hue advance of the BG:Prisma stripes per control step (a full cycle every 40 steps).
const PRISMA_HUE_PER_STEP: f64 = 0.025;
/// Stream of the episode seed that draws a randomised backdrop's colours: apart from the
/// layout's, so that the same episode seed gives the same layout with either backdrop.
const BACKDROP_STREAM: u64 = 0xBAC4_D409;

/// Ground truth of one instant, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Grip site: the end-effector point commands and metrics refer to.
    pub ee: [f64; 3],
    /// Centre of the task object.
    pub obj: [f64; 3],
    /// Origin of the task goal (pad centre, cone or cup base centre).
    pub goal: [f64; 3],
    /// Finger joint positions (opening of each finger), m.
    pub finger: [f64; 2],
    /// Position of gripper_link (the welded body), m.
    pub gripper: [f64; 3],
    /// Centre of the other task object, if the scene has two (the pushing expert avoids it).
    pub other: Option<[f64; 3]>,
}

/// A free body: its body id and the address of its 7 qpos entries.
#[derive(Debug, Clone, Copy)]
struct FreeBody {
    body: usize,
    qpos: usize,
}

/// Indices into the model, looked up once.
#[derive(Debug, Clone)]
struct Ids {
    arm_qpos: [usize; 7],
    torso_qpos: usize,
    finger_qpos: [usize; 2],
    finger_act: [usize; 2],
    grip_site: usize,
    gripper_body: usize,
    objects: Vec<FreeBody>,
    goals: Vec<FreeBody>,
    clutter: Vec<FreeBody>,
    clutter_geoms: Vec<usize>,
    prisma_geoms: Vec<usize>,
}

fn id(
    model: &MjModel,
    scenario: Scenario,
    kind: MjtObjBase,
    what: &'static str,
    name: &str,
) -> Result<usize> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::MissingName {
            scenario: scenario.name(),
            kind: what,
            name: name.to_string(),
        })
}

impl Ids {
    fn look_up(model: &MjModel, scenario: Scenario, kit: &Kit) -> Result<Self> {
        let joint_qpos = |name: &str| -> Result<usize> {
            let j = id(model, scenario, MjtObjBase::mjOBJ_JOINT, "joint", name)?;
            Ok(model.jnt_qposadr()[j] as usize)
        };
        let free = |name: String| -> Result<FreeBody> {
            Ok(FreeBody {
                body: id(model, scenario, MjtObjBase::mjOBJ_BODY, "body", &name)?,
                qpos: joint_qpos(&format!("{name}:joint"))?,
            })
        };
        let mut arm_qpos = [0; 7];
        for (slot, name) in arm_qpos.iter_mut().zip(ARM_JOINTS) {
            *slot = joint_qpos(name)?;
        }
        let n_clutter = if kit.clutter { CLUTTER_POOL.len() } else { 0 };
        let n_prisma = if kit.backdrop.striped() {
            PRISMA_STRIPES
        } else {
            0
        };
        Ok(Self {
            arm_qpos,
            torso_qpos: joint_qpos("torso_lift_joint")?,
            finger_qpos: [
                joint_qpos("r_gripper_finger_joint")?,
                joint_qpos("l_gripper_finger_joint")?,
            ],
            finger_act: [
                id(
                    model,
                    scenario,
                    MjtObjBase::mjOBJ_ACTUATOR,
                    "actuator",
                    "r_finger",
                )?,
                id(
                    model,
                    scenario,
                    MjtObjBase::mjOBJ_ACTUATOR,
                    "actuator",
                    "l_finger",
                )?,
            ],
            grip_site: id(model, scenario, MjtObjBase::mjOBJ_SITE, "site", "grip")?,
            gripper_body: id(
                model,
                scenario,
                MjtObjBase::mjOBJ_BODY,
                "body",
                "gripper_link",
            )?,
            objects: (0..kit.count)
                .map(|i| free(format!("object{i}")))
                .collect::<Result<_>>()?,
            goals: (0..kit.count)
                .map(|i| free(format!("goal{i}")))
                .collect::<Result<_>>()?,
            clutter: (0..n_clutter)
                .map(|i| free(format!("clutter{i}")))
                .collect::<Result<_>>()?,
            clutter_geoms: (0..n_clutter)
                .map(|i| {
                    id(
                        model,
                        scenario,
                        MjtObjBase::mjOBJ_GEOM,
                        "geom",
                        &format!("clutter{i}"),
                    )
                })
                .collect::<Result<_>>()?,
            prisma_geoms: (0..n_prisma)
                .map(|i| {
                    id(
                        model,
                        scenario,
                        MjtObjBase::mjOBJ_GEOM,
                        "geom",
                        &format!("prisma{i}"),
                    )
                })
                .collect::<Result<_>>()?,
        })
    }
}

/// Joint angles that put gripper_link at `target` pointing down, elbow up (planar two-link IK in
/// the plane the shoulder pan selects). Used to start each episode near its start pose, so the
/// ten settle steps only have to remove a small error.
pub fn start_pose_ik(target: [f64; 3]) -> [f64; 7] {
    let pan_axis = [
        BASE_POS[0] + TORSO_OFFSET[0] + SHOULDER_PAN_OFFSET[0],
        BASE_POS[1] + TORSO_OFFSET[1] + SHOULDER_PAN_OFFSET[1],
    ];
    let lift_z = BASE_POS[2]
        + TORSO_OFFSET[2]
        + TORSO_LIFT
        + SHOULDER_PAN_OFFSET[2]
        + SHOULDER_LIFT_OFFSET[2];
    // The wrist flex joint sits straight above gripper_link when the gripper points down.
    let wrist = [
        target[0],
        target[1],
        target[2] + WRIST_ROLL_OFFSET + GRIPPER_OFFSET,
    ];
    let (dx, dy) = (wrist[0] - pan_axis[0], wrist[1] - pan_axis[1]);
    let pan = dy.atan2(dx);
    let r = dx.hypot(dy) - SHOULDER_LIFT_OFFSET[0];
    let dz = wrist[2] - lift_z;
    let l1 = UPPERARM_ROLL_OFFSET + ELBOW_FLEX_OFFSET;
    let l2 = FOREARM_ROLL_OFFSET + WRIST_FLEX_OFFSET;
    let d2 = (r * r + dz * dz).min((l1 + l2) * (l1 + l2) * 0.999);
    let elbow = ((d2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2))
        .clamp(-1.0, 1.0)
        .acos();
    let elevation = dz.atan2(r) + (l2 * elbow.sin()).atan2(l1 + l2 * elbow.cos());
    // Positive pitch about y turns a link's x axis downwards.
    let lift = -elevation;
    let wrist_flex = std::f64::consts::FRAC_PI_2 - lift - elbow;
    // With the gripper vertical the wrist roll axis is vertical too and undoes the pan's yaw.
    [pan, lift, 0.0, elbow, 0.0, wrist_flex, pan]
}

/// Colour of prisma stripe `i` at control step `step`: a hue wheel sliding along the wall.
fn prisma_rgba(i: usize, step: u64) -> [f32; 4] {
    let hue = (i as f64 / PRISMA_STRIPES as f64 + step as f64 * PRISMA_HUE_PER_STEP).fract();
    hsv_rgba(hue, 1.0, 1.0)
}

/// Control steps from one key colouring of a drifting backdrop to the next (0.4 s; BG:Prisma's
/// hue wheel turns once in 40 steps).
const DRIFT_STEPS: u64 = 10;

type Stripes = [[f32; 4]; PRISMA_STRIPES];

/// The colours of a randomised backdrop, drawn from the episode's seed and task (so the tasks
/// of one layout differ too): key colourings of any hue, saturation 0.2-1 and value 0.25-1,
/// each stripe on its own. A still backdrop shows the first key all episode; a drifting one
/// moves linearly to the next key every [`DRIFT_STEPS`], so the target image (the
/// demonstration's last frame) and the frames before it differ behind the table.
#[derive(Debug, Clone)]
struct RandomBackdrop {
    drifting: bool,
    rng: SplitMix64,
    /// The key `from` is: colours at step `key * DRIFT_STEPS`.
    key: u64,
    from: Stripes,
    to: Stripes,
}

impl RandomBackdrop {
    fn new(episode: &EpisodeSpec, drifting: bool) -> Self {
        let task = [episode.task.object as u64, episode.task.goal as u64];
        let mut rng = SplitMix64::new(derive_seed(
            episode.seed,
            &[BACKDROP_STREAM, task[0], task[1]],
        ));
        let from = Self::draw(&mut rng);
        let to = Self::draw(&mut rng);
        Self {
            drifting,
            rng,
            key: 0,
            from,
            to,
        }
    }

    fn draw(rng: &mut SplitMix64) -> Stripes {
        std::array::from_fn(|_| {
            let hue = rng.next_f64();
            let sat = rng.uniform(0.2, 1.0);
            let val = rng.uniform(0.25, 1.0);
            hsv_rgba(hue, sat, val)
        })
    }

    /// The colours at control step `step` (steps of an episode come in order).
    fn at(&mut self, step: u64) -> Stripes {
        if !self.drifting {
            return self.from;
        }
        while self.key < step / DRIFT_STEPS {
            self.from = self.to;
            self.to = Self::draw(&mut self.rng);
            self.key += 1;
        }
        let t = (step % DRIFT_STEPS) as f32 / DRIFT_STEPS as f32;
        std::array::from_fn(|i| {
            std::array::from_fn(|c| self.from[i][c] + t * (self.to[i][c] - self.from[i][c]))
        })
    }
}

/// HSV (each in [0, 1]) to opaque RGBA.
fn hsv_rgba(hue: f64, sat: f64, val: f64) -> [f32; 4] {
    let h = hue.fract() * 6.0;
    let x = 1.0 - ((h % 2.0) - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let c = |u: f64| (val * (1.0 - sat + sat * u)) as f32;
    [c(r), c(g), c(b), 1.0]
}

/// The simulation of one scenario.
pub struct Sim {
    data: MjData<Box<MjModel>>,
    scenario: Scenario,
    kit: Kit,
    ids: Ids,
    task: crate::layout::TaskSpec,
    /// Control steps since the end of the reset.
    step: u64,
    /// This episode's stripe colours, for a randomised backdrop.
    random_backdrop: Option<RandomBackdrop>,
}

impl Sim {
    /// Compiles the scenario's scene. Allocates; do it once per process.
    pub fn new(scenario: Scenario) -> Result<Self> {
        Self::with_kit(scenario, kit(scenario))
    }

    /// The scenario's scene with another backdrop or camera view (`Kit { backdrop, view,
    /// ..kit(scenario) }`): a randomised recording, a workspace-view model's evaluation.
    pub fn with_kit(scenario: Scenario, kit: Kit) -> Result<Self> {
        let model = MjModel::from_xml_string(&mjcf_with(scenario, &kit)).map_err(|source| {
            SimError::Model {
                scenario: scenario.name(),
                source,
            }
        })?;
        let ids = Ids::look_up(&model, scenario, &kit)?;
        let data = MjData::new(Box::new(model));
        Ok(Self {
            data,
            scenario,
            kit,
            ids,
            task: crate::layout::TaskSpec { object: 0, goal: 0 },
            step: 0,
            random_backdrop: None,
        })
    }

    pub fn scenario(&self) -> Scenario {
        self.scenario
    }

    pub fn kit(&self) -> &Kit {
        &self.kit
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The MuJoCo data, for the renderer.
    pub fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }

    /// Starts `episode`: places everything, poses the arm, settles for ten control steps.
    pub fn reset(&mut self, episode: &EpisodeSpec) {
        debug_assert_eq!(episode.scenario, self.scenario);
        self.data.reset();
        self.task = episode.task;
        self.step = 0;
        let backdrop = self.kit.backdrop;
        self.random_backdrop = backdrop
            .random()
            .then(|| RandomBackdrop::new(episode, backdrop == Backdrop::DriftingStripes));
        let layout = &episode.layout;
        let start = self.start_pose(layout.start_offset);
        let arm = start_pose_ik(start);
        let ids = self.ids.clone();
        {
            let qpos = self.data.qpos_mut();
            for (adr, q) in ids.arm_qpos.iter().zip(arm) {
                qpos[*adr] = q;
            }
            qpos[ids.torso_qpos] = TORSO_LIFT;
            for adr in ids.finger_qpos {
                qpos[adr] = FINGER_RANGE[1];
            }
            let place = |qpos: &mut [f64], fb: &FreeBody, xy: [f64; 2], z: f64, yaw: f64| {
                let q = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
                qpos[fb.qpos..fb.qpos + 7]
                    .copy_from_slice(&[xy[0], xy[1], z, q[0], q[1], q[2], q[3]]);
            };
            let object_z = TABLE_Z + self.kit.object.half_extents()[2];
            for (fb, xy) in ids.objects.iter().zip(&layout.objects) {
                place(qpos, fb, *xy, object_z, 0.0);
            }
            let goal_z = TABLE_Z + self.kit.goal.rest_height();
            for (fb, xy) in ids.goals.iter().zip(&layout.goals) {
                place(qpos, fb, *xy, goal_z, 0.0);
            }
            for (slot, fb) in ids.clutter.iter().enumerate() {
                let shape = &CLUTTER_POOL[slot];
                match layout.clutter.iter().find(|c| c.pool_index == slot) {
                    Some(c) => place(qpos, fb, c.xy, TABLE_Z + shape.rest_z, c.yaw),
                    None => place(qpos, fb, parking_xy(10 + slot), shape.rest_z, 0.0),
                }
            }
        }
        for (slot, &geom) in ids.clutter_geoms.iter().enumerate() {
            let rgb = layout
                .clutter
                .iter()
                .find(|c| c.pool_index == slot)
                .map_or([0.5; 3], |c| c.rgb);
            self.set_geom_rgba(geom, [rgb[0], rgb[1], rgb[2], 1.0]);
        }
        self.data.mocap_pos_mut()[0] = start;
        self.data.mocap_quat_mut()[0] = DOWN_QUAT;
        for act in ids.finger_act {
            self.data.ctrl_mut()[act] = FINGER_RANGE[1];
        }
        self.recolour_background();
        self.data.forward();
        for _ in 0..SETTLE_STEPS * SUBSTEPS {
            self.data.step();
        }
        self.data.forward();
    }

    /// Start pose of gripper_link for this scenario's skill, plus the episode's offset.
    fn start_pose(&self, offset: [f64; 3]) -> [f64; 3] {
        let mut p = START_POS_PICK;
        if self.kit.skill == crate::scenario::Skill::Push {
            p[2] = START_Z_PUSH;
        }
        [p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]]
    }

    /// Applies one command and advances the simulation by one control step (40 ms).
    pub fn step(&mut self, action: &Action) {
        let ids = &self.ids;
        let g = self.data.xpos()[ids.gripper_body];
        let d = action.displacement();
        self.data.mocap_pos_mut()[0] = [g[0] + d[0], g[1] + d[1], g[2] + d[2]];
        self.data.mocap_quat_mut()[0] = DOWN_QUAT;
        let fd = action.finger_delta();
        for (adr, act) in ids.finger_qpos.into_iter().zip(ids.finger_act) {
            // Clamped to the finger's travel: the actuator's ctrlrange (0 .. 0.2, as in Gym) would
            // otherwise let "open" drive a finger far through its joint limit.
            let q = self.data.qpos()[adr];
            self.data.ctrl_mut()[act] = (q + fd).clamp(FINGER_RANGE[0], FINGER_RANGE[1]);
        }
        for _ in 0..SUBSTEPS {
            self.data.step();
        }
        self.step += 1;
        self.recolour_background();
        // mj_step leaves positions one substep ahead of the derived quantities: refresh them so
        // ground truth, joints and the rendered frame all describe the same instant.
        self.data.forward();
    }

    fn set_geom_rgba(&mut self, geom: usize, rgba: [f32; 4]) {
        // SAFETY: only colour values change; no size, index or address of the model does.
        unsafe { self.data.model_mut() }.geom_rgba_mut()[geom] = rgba;
    }

    /// The stripes' colours at this step: the prisma's hue wheel, or the episode's random ones.
    fn recolour_background(&mut self) {
        let random = self.random_backdrop.as_mut().map(|b| b.at(self.step));
        for i in 0..self.ids.prisma_geoms.len() {
            let rgba = random.map_or_else(|| prisma_rgba(i, self.step), |r| r[i]);
            self.set_geom_rgba(self.ids.prisma_geoms[i], rgba);
        }
    }

    /// The seven arm joint angles, shoulder_pan .. wrist_roll (the controller's proprioception).
    pub fn joints(&self) -> [f32; 7] {
        let qpos = self.data.qpos();
        self.ids.arm_qpos.map(|adr| qpos[adr] as f32)
    }

    /// Ground truth for labels and metrics.
    pub fn truth(&self) -> Truth {
        let xpos = self.data.xpos();
        let qpos = self.data.qpos();
        Truth {
            ee: self.data.site_xpos()[self.ids.grip_site],
            obj: xpos[self.ids.objects[self.task.object].body],
            goal: xpos[self.ids.goals[self.task.goal].body],
            finger: self.ids.finger_qpos.map(|adr| qpos[adr]),
            gripper: xpos[self.ids.gripper_body],
            other: self
                .ids
                .objects
                .get(1 - self.task.object.min(1))
                .filter(|_| self.ids.objects.len() > 1)
                .map(|f| xpos[f.body]),
        }
    }

    /// Where the mocap body (the weld's target for gripper_link) is.
    pub fn mocap_target(&self) -> [f64; 3] {
        self.data.mocap_pos()[0]
    }

    /// gripper_link's x axis in the world: (0, 0, -1) when the gripper points straight down.
    pub fn gripper_axis(&self) -> [f64; 3] {
        let m = self.data.xmat()[self.ids.gripper_body];
        [m[0], m[3], m[6]]
    }

    /// Positions of all task objects and goals (for layout checks).
    pub fn item_positions(&self) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let xpos = self.data.xpos();
        (
            self.ids.objects.iter().map(|f| xpos[f.body]).collect(),
            self.ids.goals.iter().map(|f| xpos[f.body]).collect(),
        )
    }
}
