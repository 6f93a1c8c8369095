//! A Fetch-like arm from primitive geoms with the Fetch's kinematics (docs/scene.md, Robot).
//!
//! The arm has no joint actuators: as in Gym's Fetch tasks a mocap body, welded to
//! `gripper_link`, drags the gripper and the joints follow. Links are gravity compensated so the
//! weld does not have to hold the arm's weight, which keeps the gripper where it is sent.
//! Robot geoms collide with the world and the objects but not with each other
//! (contype 2 / conaffinity 1 against the world's 1 / 1).

use super::v3;
use crate::geometry::*;

/// Fetch colours: grey and blue links, a light base.
const GREY: &str = "0.36 0.36 0.38 1";
const BLUE: &str = "0.09 0.42 0.72 1";
const WHITE: &str = "0.82 0.82 0.80 1";
const DARK: &str = "0.12 0.12 0.13 1";

/// Finger actuator gain (docs/scene.md, Robot) and the weld's stiffness: a 10 ms time constant
/// lets the gripper cover most of a 5 cm command within one 40 ms control step.
const FINGER_KP: f64 = 30000.0;
const WELD_SOLREF: &str = "0.015 1";

pub fn defaults() -> String {
    format!(
        r#"    <default class="robot">
      <geom contype="2" conaffinity="1" group="1" condim="3"/>
      <joint damping="4" armature="0.05" limited="auto"/>
      <default class="finger">
        <geom type="box" size="{finger}" condim="4" friction="1 0.05 0.01" rgba="{DARK}"
              solref="0.005 1" solimp="0.95 0.99 0.001"/>
        <joint type="slide" range="{r0} {r1}" damping="100" armature="0.01"
               solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
      </default>
    </default>"#,
        finger = v3(FINGER_HALF),
        r0 = FINGER_RANGE[0],
        r1 = FINGER_RANGE[1],
    )
}

/// A capsule along a link's x axis from 0 to `len`.
fn link(len: f64, r: f64, rgba: &str, mass: f64) -> String {
    format!(
        r#"<geom type="capsule" fromto="0 0 0 {len} 0 0" size="{r}" rgba="{rgba}" mass="{mass}"/>"#
    )
}

/// A joint housing: a short cylinder across the link (visual bulk at the hinge).
fn housing(r: f64, half: f64, rgba: &str) -> String {
    format!(
        r#"<geom type="cylinder" size="{r} {half}" quat="0.7071068 0.7071068 0 0" rgba="{rgba}" mass="0"/>"#
    )
}

pub fn bodies() -> String {
    let torso_z = TORSO_OFFSET[2];
    format!(
        r#"    <body name="base_link" pos="{base}" childclass="robot">
      <geom name="base" type="cylinder" size="0.28 0.17" pos="-0.03 0 0.19" rgba="{WHITE}" mass="50"/>
      <geom type="cylinder" size="0.285 0.02" pos="-0.03 0 0.02" rgba="{DARK}" mass="0"/>
      <body name="torso_lift_link" pos="{tx} 0 {torso_z}">
        <joint name="torso_lift_joint" type="slide" axis="0 0 1" range="{tr0} {tr1}" damping="1000"/>
        <geom name="torso" type="box" size="0.11 0.16 0.23" pos="-0.02 0 0.17" rgba="{WHITE}" mass="10"/>
        <geom type="cylinder" size="0.04 0.06" pos="0.01 0 0.45" rgba="{GREY}" mass="0"/>
        <geom name="head" type="box" size="0.1 0.13 0.07" pos="0.04 0 0.56" rgba="{WHITE}" mass="0"/>
        <geom type="box" size="0.02 0.1 0.025" pos="0.13 0 0.57" rgba="{DARK}" mass="0"/>
        <body name="shoulder_pan_link" pos="{sp}" gravcomp="1">
          <joint name="shoulder_pan_joint" axis="0 0 1" range="-1.6056 1.6056"/>
          <geom type="cylinder" size="0.065 0.05" pos="0 0 0.02" rgba="{GREY}" mass="2.56"/>
          {sp_link}
          <body name="shoulder_lift_link" pos="{sl}" gravcomp="1">
            <joint name="shoulder_lift_joint" axis="0 1 0" range="-1.221 1.518"/>
            {sl_link}
            {sl_housing}
            <body name="upperarm_roll_link" pos="{UPPERARM_ROLL_OFFSET} 0 0" gravcomp="1">
              <joint name="upperarm_roll_joint" axis="1 0 0"/>
              {ur_link}
              <body name="elbow_flex_link" pos="{ELBOW_FLEX_OFFSET} 0 0" gravcomp="1">
                <joint name="elbow_flex_joint" axis="0 1 0" range="-2.251 2.251"/>
                {ef_link}
                {ef_housing}
                <body name="forearm_roll_link" pos="{FOREARM_ROLL_OFFSET} 0 0" gravcomp="1">
                  <joint name="forearm_roll_joint" axis="1 0 0"/>
                  {fr_link}
                  <body name="wrist_flex_link" pos="{WRIST_FLEX_OFFSET} 0 0" gravcomp="1">
                    <joint name="wrist_flex_joint" axis="0 1 0" range="-2.16 2.16"/>
                    {wf_link}
                    {wf_housing}
                    <body name="wrist_roll_link" pos="{WRIST_ROLL_OFFSET} 0 0" gravcomp="1">
                      <joint name="wrist_roll_joint" axis="1 0 0"/>
                      <geom type="cylinder" fromto="0 0 0 0.085 0 0" size="0.042" rgba="{GREY}" mass="0.14"/>
                      <body name="gripper_link" pos="{GRIPPER_OFFSET} 0 0" gravcomp="1">
                        <geom name="palm" type="box" size="0.025 0.062 0.03" pos="-0.065 0 0" rgba="{GREY}" mass="1.52"/>
                        <site name="grip" pos="{GRIP_SITE_OFFSET} 0 0" size="0.004" rgba="1 0 0 0" group="4"/>
                        <body name="r_gripper_finger_link" pos="0 -{FINGER_OFFSET} 0" gravcomp="1">
                          <joint name="r_gripper_finger_joint" class="finger" axis="0 -1 0"/>
                          <geom name="r_finger" class="finger" mass="0.1"/>
                        </body>
                        <body name="l_gripper_finger_link" pos="0 {FINGER_OFFSET} 0" gravcomp="1">
                          <joint name="l_gripper_finger_joint" class="finger" axis="0 1 0"/>
                          <geom name="l_finger" class="finger" mass="0.1"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="mocap" mocap="true" pos="{start}" quat="0.7071068 0 0.7071068 0">
      <site name="mocap" size="0.005" rgba="0 1 0 0" group="4"/>
    </body>"#,
        base = v3(BASE_POS),
        tx = TORSO_OFFSET[0],
        tr0 = TORSO_RANGE[0],
        tr1 = TORSO_RANGE[1],
        sp = v3(SHOULDER_PAN_OFFSET),
        sp_link = link(SHOULDER_LIFT_OFFSET[0], 0.055, GREY, 0.0),
        sl = v3(SHOULDER_LIFT_OFFSET),
        sl_link = link(UPPERARM_ROLL_OFFSET - 0.03, 0.058, BLUE, 2.66),
        sl_housing = housing(0.062, 0.065, BLUE),
        ur_link = link(ELBOW_FLEX_OFFSET - 0.02, 0.054, GREY, 2.33),
        ef_link = link(FOREARM_ROLL_OFFSET - 0.03, 0.052, BLUE, 2.13),
        ef_housing = housing(0.056, 0.06, BLUE),
        fr_link = link(WRIST_FLEX_OFFSET - 0.02, 0.048, GREY, 1.66),
        wf_link = link(WRIST_ROLL_OFFSET - 0.03, 0.046, BLUE, 1.73),
        wf_housing = housing(0.05, 0.052, BLUE),
        start = v3(START_POS_PICK),
    )
}

/// The mocap weld (gripper_link coincides with the mocap body), the torso hold and the finger
/// coupling. Fetch's fingers are driven together; left independent, a held cube accelerated
/// along the finger axis shoves one finger open a little each step (each step's target is
/// relative to where the finger is), until it drops.
pub fn equality() -> String {
    format!(
        r#"    <weld name="grip_weld" body1="mocap" body2="gripper_link" relpose="0 0 0 1 0 0 0" solref="{WELD_SOLREF}" solimp="0.9 0.95 0.001"/>
    <joint name="torso_hold" joint1="torso_lift_joint" polycoef="{TORSO_LIFT} 0 0 0 0"/>
    <joint name="finger_coupling" joint1="l_gripper_finger_joint" joint2="r_gripper_finger_joint" polycoef="0 1 0 0 0" solref="0.005 1"/>"#
    )
}

/// Position actuators on the two fingers (docs/scene.md, Robot).
pub fn actuators() -> String {
    format!(
        r#"    <position name="r_finger" joint="r_gripper_finger_joint" kp="{FINGER_KP}" ctrlrange="0 0.2"/>
    <position name="l_finger" joint="l_gripper_finger_joint" kp="{FINGER_KP}" ctrlrange="0 0.2"/>"#
    )
}
