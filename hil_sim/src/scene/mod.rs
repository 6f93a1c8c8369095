//! MJCF generation: one model per scenario, written from the figures in [`crate::geometry`].
//!
//! Rendering runs on a CPU (Mesa llvmpipe), so the visual settings are chosen for speed: no
//! shadow map and no multisampling (tens of ms per frame otherwise), coarser tessellation of
//! round geoms (16 x 8 instead of 28 x 16: a third of the render time), a coarse rendering grid
//! for the floor plane (a fine one is thousands of quads), and no reflections.
//!
//! The model holds every body an episode of the scenario can use; an episode only moves them
//! (free joints) and recolours distractors, so the model, and with it the renderer's GPU
//! context, is compiled once per process. Names of bodies, sites and joints are the contract
//! between this module and [`crate::sim`].

mod objects;
mod robot;
mod world;

pub use objects::parking_xy;
pub use world::PRISMA_STRIPES;

use crate::geometry::MAX_RES;
use crate::scenario::{Kit, Scenario};

/// Formats a vector as MJCF's space-separated list.
pub(crate) fn v3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// The MJCF document of a scenario with a kit (its own, `kit(scenario)`, or a recording's
/// backdrop).
pub fn mjcf_with(scenario: Scenario, kit: &Kit) -> String {
    format!(
        r#"<mujoco model="geeco-{name}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>
  <option timestep="{timestep}" cone="elliptic" integrator="implicitfast" impratio="5"/>
  <visual>
    <global offwidth="{res}" offheight="{res}"/>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="8" numquads="1"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.1 0.1 0.1"/>
    <map znear="0.02"/>
  </visual>
  <asset>
{world_assets}
{object_assets}
  </asset>
  <default>
{robot_defaults}
{object_defaults}
  </default>
  <worldbody>
{world}
{robot}
{objects}
  </worldbody>
  <equality>
{robot_equality}
  </equality>
  <actuator>
{robot_actuators}
  </actuator>
</mujoco>
"#,
        name = scenario.name(),
        timestep = crate::control::TIMESTEP,
        res = MAX_RES,
        world_assets = world::assets(),
        object_assets = objects::assets(kit),
        robot_defaults = robot::defaults(),
        object_defaults = objects::defaults(),
        world = world::bodies(kit),
        robot = robot::bodies(),
        objects = objects::bodies(kit),
        robot_equality = robot::equality(),
        robot_actuators = robot::actuators(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scenario_compiles() {
        for s in Scenario::ALL {
            let xml = mjcf_with(s, &crate::scenario::kit(s));
            if let Err(e) = mujoco_rs::prelude::MjModel::from_xml_string(&xml) {
                panic!("{s}: {e:?}\n{xml}");
            }
        }
    }
}
