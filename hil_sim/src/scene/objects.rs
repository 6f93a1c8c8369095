//! Task objects, goals and distractors. All are free bodies; [`crate::sim`] places them.
//!
//! Bodies are named `object{i}`, `goal{i}` and `clutter{i}`, each with a free joint named
//! `<body>:joint`. New shapes (nut, cone, cup) are built from boxes and a generated convex mesh.

use std::f64::consts::PI;
use std::fmt::Write;

use super::v3;
use crate::geometry::*;
use crate::layout::CLUTTER_POOL;
use crate::scenario::{GoalKind, Kit, ObjectKind};

/// Segments of the cone mesh's base circle and staves of the cup's wall.
const CONE_SEGMENTS: usize = 24;
const CUP_STAVES: usize = 16;

/// Where unused bodies wait: on the floor, out of the camera's view, one per slot.
pub fn parking_xy(slot: usize) -> [f64; 2] {
    [-2.0 - 0.25 * slot as f64, -3.0]
}

pub fn assets(kit: &Kit) -> String {
    if kit.goal != GoalKind::Cone {
        return String::new();
    }
    let mut vertex = String::new();
    for i in 0..CONE_SEGMENTS {
        let a = 2.0 * PI * i as f64 / CONE_SEGMENTS as f64;
        write!(vertex, "{:.5} {:.5} 0 ", CONE_R * a.cos(), CONE_R * a.sin())
            .expect("write to String");
    }
    write!(vertex, "0 0 {CONE_H}").expect("write to String");
    format!(r#"    <mesh name="cone" vertex="{vertex}"/>"#)
}

pub fn defaults() -> String {
    r#"    <default class="object">
      <geom condim="6" contype="1" conaffinity="1" group="2"/>
      <joint type="free" damping="0.01"/>
    </default>"#
        .to_string()
}

fn rgba(rgb: [f64; 3]) -> String {
    format!("{} {} {} 1", rgb[0], rgb[1], rgb[2])
}

fn object_geoms(kind: ObjectKind, colour: &str) -> String {
    match kind {
        ObjectKind::Cube => format!(
            r#"<geom type="box" size="{h} {h} {h}" rgba="{colour}" mass="{CUBE_MASS}"/>"#,
            h = CUBE_HALF
        ),
        ObjectKind::Ball => {
            format!(r#"<geom type="sphere" size="{BALL_R}" rgba="{colour}" mass="{BALL_MASS}"/>"#)
        }
        ObjectKind::Nut => {
            // Six boxes on a hexagon whose flats face +-y, where the fingers close.
            let radial = (NUT_OUTER_R - NUT_HOLE_R) / 2.0;
            let r = (NUT_OUTER_R + NUT_HOLE_R) / 2.0;
            let tangential = NUT_OUTER_R * (PI / 6.0).tan();
            let mass = NUT_MASS / 6.0;
            (0..6)
                .map(|k| {
                    let a = PI / 2.0 + k as f64 * PI / 3.0;
                    let (x, y) = (r * a.cos(), r * a.sin());
                    format!(
                        r#"<geom type="box" size="{radial} {tangential} {NUT_HALF_H}" pos="{x:.5} {y:.5} 0" euler="0 0 {a:.5}" rgba="{colour}" mass="{mass}"/>"#
                    )
                })
                .collect::<Vec<_>>()
                .join("\n      ")
        }
    }
}

fn goal_geoms(kind: GoalKind, colour: &str) -> String {
    match kind {
        GoalKind::Pad => format!(
            r#"<geom type="box" size="{}" rgba="{colour}" mass="{PAD_MASS}"/>"#,
            v3(PAD_HALF)
        ),
        GoalKind::FlatPad => format!(
            r#"<geom type="box" size="{}" rgba="{colour}" mass="{FLAT_PAD_MASS}"/>"#,
            v3(FLAT_PAD_HALF)
        ),
        GoalKind::Cone => {
            format!(r#"<geom type="mesh" mesh="cone" rgba="{colour}" mass="{CONE_MASS}"/>"#)
        }
        GoalKind::Cup => {
            let wall_r = CUP_INNER_R + CUP_WALL / 2.0;
            let tangential = (CUP_INNER_R + CUP_WALL) * (PI / CUP_STAVES as f64).tan();
            let stave_mass = CUP_MASS * 0.6 / CUP_STAVES as f64;
            let mut s = format!(
                r#"<geom type="cylinder" size="{} {}" pos="0 0 {}" rgba="{colour}" mass="{}"/>"#,
                CUP_INNER_R + CUP_WALL,
                CUP_WALL / 2.0,
                CUP_WALL / 2.0,
                CUP_MASS * 0.4
            );
            for k in 0..CUP_STAVES {
                let a = 2.0 * PI * k as f64 / CUP_STAVES as f64;
                write!(
                    s,
                    r#"
      <geom type="box" size="{} {tangential:.5} {CUP_HALF_H}" pos="{:.5} {:.5} {CUP_HALF_H}" euler="0 0 {a:.5}" rgba="{colour}" mass="{stave_mass}"/>"#,
                    CUP_WALL / 2.0,
                    wall_r * a.cos(),
                    wall_r * a.sin()
                )
                .expect("write to String");
            }
            s
        }
    }
}

fn free_body(name: &str, slot: usize, geoms: &str) -> String {
    let [x, y] = parking_xy(slot);
    format!(
        r#"    <body name="{name}" pos="{x} {y} 0.2" childclass="object">
      <joint name="{name}:joint"/>
      {geoms}
    </body>
"#
    )
}

/// The scenario's objects, goals and (FG:Clutter) the whole distractor pool.
pub fn bodies(kit: &Kit) -> String {
    let mut s = String::new();
    let mut slot = 0;
    for (i, rgb) in OBJECT_RGB.iter().take(kit.count).enumerate() {
        s += &free_body(
            &format!("object{i}"),
            slot,
            &object_geoms(kit.object, &rgba(*rgb)),
        );
        slot += 1;
    }
    for (i, rgb) in GOAL_RGB.iter().take(kit.count).enumerate() {
        s += &free_body(
            &format!("goal{i}"),
            slot,
            &goal_geoms(kit.goal, &rgba(*rgb)),
        );
        slot += 1;
    }
    if kit.clutter {
        for (i, c) in CLUTTER_POOL.iter().enumerate() {
            let geom = format!(
                r#"<geom name="clutter{i}" type="{}" size="{}" rgba="0.5 0.5 0.5 1" mass="0.2"/>"#,
                c.geom_type,
                v3(c.size)
            );
            s += &free_body(&format!("clutter{i}"), slot, &geom);
            slot += 1;
        }
    }
    s
}
