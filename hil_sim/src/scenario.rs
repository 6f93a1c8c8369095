//! What each scenario puts on the table. The scenario ids themselves are the controller's
//! ([`geeco::msg::Scenario`]), so both processes name scenes the same way.

pub use geeco::msg::{Scenario, View};

use crate::geometry::*;

/// The manipulation skill a scenario's task needs; it picks the expert and the final metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skill {
    PickPlace,
    Push,
}

/// What the camera sees behind the table.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Backdrop {
    /// The papered back wall.
    #[default]
    Wall,
    /// Stripes whose hues slide along the back wall every step (BG:Prisma, a test scene).
    Prisma,
    /// The same stripes, each a random colour drawn per episode and held still: domain
    /// randomisation for recordings (`hil_sim record --backdrop random-stripes`); no scenario
    /// has it.
    RandomStripes,
    /// The same random stripes, each moving to a new random colour every 10 control steps: the
    /// background changes during the episode and between the frames and the target image, as
    /// on BG:Prisma, but along random paths (`hil_sim record --backdrop drifting-stripes`).
    DriftingStripes,
}

impl Backdrop {
    /// Whether the back wall is made of stripes.
    pub const fn striped(self) -> bool {
        !matches!(self, Backdrop::Wall)
    }

    /// Whether the stripes' colours are drawn at random (a recording's domain randomisation).
    pub const fn random(self) -> bool {
        matches!(self, Backdrop::RandomStripes | Backdrop::DriftingStripes)
    }

    /// The name on the command line and in `meta.json`.
    pub const fn name(self) -> &'static str {
        match self {
            Backdrop::Wall => "wall",
            Backdrop::Prisma => "prisma",
            Backdrop::RandomStripes => "random-stripes",
            Backdrop::DriftingStripes => "drifting-stripes",
        }
    }
}

/// Shape of the task objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    Cube,
    Nut,
    Ball,
}

/// Shape of the goals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalKind {
    Pad,
    FlatPad,
    Cone,
    Cup,
}

impl ObjectKind {
    /// Half-extents of the footprint on the table (x, y) and the half-height.
    pub const fn half_extents(self) -> [f64; 3] {
        match self {
            ObjectKind::Cube => [CUBE_HALF, CUBE_HALF, CUBE_HALF],
            // The ring's corners stick out to outer_r / cos 30deg along x.
            ObjectKind::Nut => [NUT_OUTER_R * 1.155, NUT_OUTER_R, NUT_HALF_H],
            ObjectKind::Ball => [BALL_R, BALL_R, BALL_R],
        }
    }
}

impl GoalKind {
    /// Half-extents of the footprint on the table (x, y).
    pub const fn footprint(self) -> [f64; 2] {
        match self {
            GoalKind::Pad => [PAD_HALF[0], PAD_HALF[1]],
            GoalKind::FlatPad => [FLAT_PAD_HALF[0], FLAT_PAD_HALF[1]],
            GoalKind::Cone => [CONE_R, CONE_R],
            GoalKind::Cup => [CUP_INNER_R + CUP_WALL, CUP_INNER_R + CUP_WALL],
        }
    }

    /// Height of the body origin above the table surface when it rests there.
    pub const fn rest_height(self) -> f64 {
        match self {
            GoalKind::Pad => PAD_HALF[2],
            GoalKind::FlatPad => FLAT_PAD_HALF[2],
            // The cone mesh and the cup are built from their base up.
            GoalKind::Cone | GoalKind::Cup => 0.0,
        }
    }
}

/// Everything a scenario puts in the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kit {
    pub object: ObjectKind,
    pub goal: GoalKind,
    /// Number of task objects and of goals (equal in every scenario).
    pub count: usize,
    /// Extra random distractors on the table (FG:Clutter).
    pub clutter: bool,
    pub backdrop: Backdrop,
    /// The camera's view (every scenario's is the paper's; a recording may ask for another).
    pub view: View,
    pub skill: Skill,
}

/// The kit of a scenario.
pub const fn kit(s: Scenario) -> Kit {
    let base = Kit {
        object: ObjectKind::Cube,
        goal: GoalKind::Pad,
        count: 2,
        clutter: false,
        backdrop: Backdrop::Wall,
        view: View::Paper,
        skill: Skill::PickPlace,
    };
    match s {
        Scenario::Goal1Cube1 => Kit { count: 1, ..base },
        Scenario::Goal2Cube2Pick => base,
        Scenario::Goal2Cube2Push => Kit {
            goal: GoalKind::FlatPad,
            skill: Skill::Push,
            ..base
        },
        Scenario::FgClutter => Kit {
            clutter: true,
            ..base
        },
        Scenario::BgPrisma => Kit {
            backdrop: Backdrop::Prisma,
            ..base
        },
        Scenario::NutOnCone => Kit {
            object: ObjectKind::Nut,
            goal: GoalKind::Cone,
            ..base
        },
        Scenario::BallInCup => Kit {
            object: ObjectKind::Ball,
            goal: GoalKind::Cup,
            ..base
        },
    }
}

/// Parses a camera view name for clap, listing the valid names on error.
pub fn parse_view(name: &str) -> Result<View, String> {
    View::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = View::ALL.iter().map(|v| v.name()).collect();
        format!("unknown view '{name}'; one of: {}", names.join(", "))
    })
}

/// Parses a scenario name for clap, listing the valid names on error.
pub fn parse_scenario(name: &str) -> Result<Scenario, String> {
    Scenario::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = Scenario::ALL.iter().map(|s| s.name()).collect();
        format!("unknown scenario '{name}'; one of: {}", names.join(", "))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_lists_names() {
        assert_eq!(parse_scenario("bg-prisma"), Ok(Scenario::BgPrisma));
        let err = parse_scenario("nope").unwrap_err();
        assert!(err.contains("goal2cube2-pick"));
    }
}
