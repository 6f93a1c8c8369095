//! Every figure of the scene and the robot in one place (docs/scene.md), so the MJCF generator,
//! the layout sampler, the expert and the tests cannot disagree.

/// World position of `base_link` (the parked mobile base).
pub const BASE_POS: [f64; 3] = [0.6919, 0.7441, 0.0];
/// Torso lift: held at the bottom of its range. The low shoulder gives the arm the reach it needs
/// for the near corners of the spawn area with the gripper pointing down.
pub const TORSO_LIFT: f64 = 0.0386;
pub const TORSO_RANGE: [f64; 2] = [0.0386, 0.3861];

/// Table body centre; the top box sits `TABLE_TOP_OFFSET` above it.
pub const TABLE_POS: [f64; 3] = [1.40, 0.75, 0.135];
pub const TABLE_TOP_HALF: [f64; 3] = [0.35, 0.45, 0.015];
pub const TABLE_TOP_OFFSET: f64 = 0.1335;
pub const TABLE_LEG_HALF: [f64; 3] = [0.04, 0.04, 0.1335];
pub const TABLE_LEG_OFFSET: [f64; 2] = [0.29, 0.39];
/// z of the table surface: 0.135 + 0.1335 + 0.015.
pub const TABLE_Z: f64 = TABLE_POS[2] + TABLE_TOP_OFFSET + TABLE_TOP_HALF[2];

/// Spawn area of objects and pads (x range, y range) and its jittered grid.
pub const SPAWN_X: [f64; 2] = [1.075, 1.425];
pub const SPAWN_Y: [f64; 2] = [0.35, 1.15];
pub const GRID: [usize; 2] = [4, 7];

/// Cubes (task objects of the Goal*Cube* scenes).
pub const CUBE_HALF: f64 = 0.025;
pub const CUBE_MASS: f64 = 2.0;
/// Pads for pick-and-place, and the flat heavy pads for pushing.
pub const PAD_HALF: [f64; 3] = [0.05, 0.05, 0.0125];
pub const PAD_MASS: f64 = 2.0;
pub const FLAT_PAD_HALF: [f64; 3] = [0.05, 0.05, 0.0005];
pub const FLAT_PAD_MASS: f64 = 1000.0;

/// Colours of object 0, object 1 and goal 0, goal 1.
pub const OBJECT_RGB: [[f64; 3]; 2] = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]];
pub const GOAL_RGB: [[f64; 3]; 2] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]];

/// Nut (nut-on-cone): a hexagonal ring of six boxes.
pub const NUT_OUTER_R: f64 = 0.034;
pub const NUT_HOLE_R: f64 = 0.017;
pub const NUT_HALF_H: f64 = 0.0125;
pub const NUT_MASS: f64 = 0.5;
/// Cone (nut-on-cone goal): a convex mesh, base radius and height.
pub const CONE_R: f64 = 0.035;
pub const CONE_H: f64 = 0.07;
pub const CONE_MASS: f64 = 5.0;
/// Ball and cup (ball-in-cup).
pub const BALL_R: f64 = 0.025;
pub const BALL_MASS: f64 = 0.5;
pub const CUP_INNER_R: f64 = 0.042;
pub const CUP_WALL: f64 = 0.006;
pub const CUP_HALF_H: f64 = 0.03;
pub const CUP_MASS: f64 = 5.0;

/// Arm chain: (body, offset from parent, joint axis, range). Offsets: docs/scene.md, Robot.
pub const SHOULDER_PAN_OFFSET: [f64; 3] = [0.1195, 0.0, 0.3486];
pub const TORSO_OFFSET: [f64; 3] = [-0.0869, 0.0, 0.3774];
pub const SHOULDER_LIFT_OFFSET: [f64; 3] = [0.117, 0.0, 0.06];
pub const UPPERARM_ROLL_OFFSET: f64 = 0.219;
pub const ELBOW_FLEX_OFFSET: f64 = 0.133;
pub const FOREARM_ROLL_OFFSET: f64 = 0.197;
pub const WRIST_FLEX_OFFSET: f64 = 0.1245;
pub const WRIST_ROLL_OFFSET: f64 = 0.1385;
pub const GRIPPER_OFFSET: f64 = 0.1664;
/// The grip site sits this far ahead of gripper_link along its x axis.
pub const GRIP_SITE_OFFSET: f64 = 0.02;
pub const FINGER_OFFSET: f64 = 0.0159;
pub const FINGER_HALF: [f64; 3] = [0.0385, 0.007, 0.0135];
pub const FINGER_RANGE: [f64; 2] = [0.0, 0.05];

/// Names of the seven arm joints, in proprioception order.
pub const ARM_JOINTS: [&str; 7] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
];

/// Start pose of gripper_link for pick-and-place (docs/scene.md, Control interface); pushing
/// starts higher.
pub const START_POS_PICK: [f64; 3] = [1.3419, 0.7491, 0.555];
pub const START_Z_PUSH: f64 = 0.8;
/// Half-width of the uniform random offset added to the start pose on each axis.
pub const START_JITTER: f64 = 0.02;

/// The camera (docs/scene.md, Scene).
pub const CAMERA_POS: [f64; 3] = [3.19, 0.744, 1.40];
pub const CAMERA_EULER: [f64; 3] = [0.0, 1.1, 1.57];
pub const CAMERA_FOVY_DEG: f64 = 43.3;
/// The same camera narrowed onto the workspace (`View::Workspace`, docs/scene.md, Camera views):
/// the spawn area with the pushing line-up's 10 cm margin spans the frame's width, and the
/// pushing start pose stays in the top quarter; a pixel at the table's centre spans 1.8 cm at
/// 64 px instead of 2.6.
pub const WORKSPACE_CAMERA_FOVY_DEG: f64 = 30.0;
/// Largest frame we render (the wire format's largest); MuJoCo's offscreen buffer is sized to it.
pub use geeco::msg::MAX_RES;
