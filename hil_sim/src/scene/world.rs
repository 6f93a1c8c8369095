//! Floor, walls, table, light and camera (docs/scene.md, Scene).

use super::v3;
use crate::geometry::*;
use crate::scenario::{Kit, View};

/// Stripes of a striped back wall (BG:Prisma, and randomised recordings); [`crate::sim`] colours
/// them.
pub const PRISMA_STRIPES: usize = 12;
/// x of the wall behind the robot, which fills the top of the camera's view.
const BACK_WALL_X: f64 = -0.4;
/// y of the two side walls.
const SIDE_WALL_Y: [f64; 2] = [-1.0, 2.5];
const WALL_HEIGHT: f64 = 3.0;

/// Procedural textures: a plank floor, papered walls and a wooden table top.
pub fn assets() -> String {
    r#"    <texture name="floor_tex" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.55 0.37 0.22" rgb2="0.47 0.30 0.17" mark="edge" markrgb="0.30 0.19 0.10"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="3 18"/>
    <texture name="wall_tex" type="2d" builtin="checker" width="128" height="128"
             rgb1="0.86 0.82 0.72" rgb2="0.80 0.75 0.64" mark="random" random="0.04" markrgb="0.62 0.55 0.45"/>
    <material name="wall_mat" texture="wall_tex" texrepeat="8 4"/>
    <texture name="table_tex" type="2d" builtin="flat" width="256" height="256"
             rgb1="0.62 0.50 0.38" mark="random" random="0.15" markrgb="0.52 0.40 0.29"/>
    <material name="table_mat" texture="table_tex" texrepeat="2 2" specular="0.2"/>
    <material name="leg_mat" rgba="0.25 0.25 0.27 1" specular="0.3"/>"#
        .to_string()
}

fn back_wall(kit: &Kit) -> String {
    let h = WALL_HEIGHT / 2.0;
    let half_y = (SIDE_WALL_Y[1] - SIDE_WALL_Y[0]) / 2.0;
    let cy = (SIDE_WALL_Y[1] + SIDE_WALL_Y[0]) / 2.0;
    if !kit.backdrop.striped() {
        return format!(
            r#"    <geom name="wall_back" type="box" size="0.01 {half_y} {h}" pos="{BACK_WALL_X} {cy} {h}" material="wall_mat" contype="0" conaffinity="0"/>"#
        );
    }
    // Vertical stripes without a material: their geom rgba is what the renderer shows.
    let w = half_y / PRISMA_STRIPES as f64;
    (0..PRISMA_STRIPES)
        .map(|i| {
            let y = SIDE_WALL_Y[0] + w * (2 * i + 1) as f64;
            format!(
                r#"    <geom name="prisma{i}" type="box" size="0.01 {w} {h}" pos="{BACK_WALL_X} {y} {h}" rgba="1 1 1 1" contype="0" conaffinity="0"/>"#
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Static bodies of the world.
pub fn bodies(kit: &Kit) -> String {
    let h = WALL_HEIGHT / 2.0;
    let side_half_x = 2.5;
    let side_cx = BACK_WALL_X + side_half_x;
    let [lx, ly] = TABLE_LEG_OFFSET;
    let legs: String = [(lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly)]
        .iter()
        .enumerate()
        .map(|(i, (x, y))| {
            format!(
                r#"      <geom name="table_leg{i}" type="box" size="{}" pos="{x} {y} 0" material="leg_mat"/>
"#,
                v3(TABLE_LEG_HALF)
            )
        })
        .collect();
    let [cx, cy, cz] = CAMERA_POS;
    let fovy = match kit.view {
        View::Paper => CAMERA_FOVY_DEG,
        View::Workspace => WORKSPACE_CAMERA_FOVY_DEG,
    };
    format!(
        r#"    <light name="spot" mode="fixed" directional="false" pos="2.7 -0.5 1.3" dir="-1.7 1.4 -1.2"
           diffuse="0.7 0.7 0.7" specular="0.3 0.3 0.3" cutoff="60" exponent="2" castshadow="false"/>
    <camera name="external_camera_1" mode="fixed" pos="{cx} {cy} {cz}" euler="{cam_euler}" fovy="{fovy}"/>
    <geom name="floor" type="plane" size="6 6 2" pos="1 0.75 0" material="floor_mat"/>
{back}
    <geom name="wall_left" type="box" size="{side_half_x} 0.01 {h}" pos="{side_cx} {y0} {h}" material="wall_mat" contype="0" conaffinity="0"/>
    <geom name="wall_right" type="box" size="{side_half_x} 0.01 {h}" pos="{side_cx} {y1} {h}" material="wall_mat" contype="0" conaffinity="0"/>
    <body name="table" pos="{table_pos}">
      <geom name="table_top" type="box" size="{top_half}" pos="0 0 {TABLE_TOP_OFFSET}" material="table_mat"/>
{legs}    </body>"#,
        cam_euler = v3(CAMERA_EULER),
        back = back_wall(kit),
        y0 = SIDE_WALL_Y[0],
        y1 = SIDE_WALL_Y[1],
        table_pos = v3(TABLE_POS),
        top_half = v3(TABLE_TOP_HALF),
    )
}
