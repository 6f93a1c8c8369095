//! Success metrics (docs/expert_and_metrics.md, Metrics), evaluated on every step, and binomial
//! confidence intervals.
//!
//! - reach: the grip site came within 6.25 cm of the task object at some step;
//! - pick: the grip site came within 2.5 cm of the object at some step while the fingers were
//!   closed, meaning their mean opening was below [`FINGERS_CLOSED_BELOW`] (half their travel:
//!   a finger holding a 5 cm cube sits at about 1.6 cm, a wide-open one at 5 cm);
//! - place / push: the object is within 5 cm (horizontal) of the task's goal at the last step.

use serde::{Deserialize, Serialize};

use crate::scenario::Skill;
use crate::sim::Truth;

pub const REACH_DIST: f64 = 0.0625;
pub const PICK_DIST: f64 = 0.025;
pub const GOAL_DIST: f64 = 0.05;
pub const FINGERS_CLOSED_BELOW: f64 = 0.025;

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn horizontal_dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The result of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub reach: bool,
    pub pick: bool,
    /// Place (pick-and-place skill) or push (pushing skill) success.
    pub goal: bool,
    /// Horizontal distance of the object to the goal at the last step, m.
    pub final_obj_goal_dist: f64,
    /// Closest approach of the grip site to the object, m.
    pub min_ee_obj_dist: f64,
    /// States evaluated (commands applied + 1).
    pub evaluations: u32,
}

/// Accumulates the metrics of one episode, one state at a time. Allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct MetricTracker {
    reach: bool,
    pick: bool,
    last_goal_dist: f64,
    min_ee_obj: f64,
    evaluations: u32,
}

impl Default for MetricTracker {
    fn default() -> Self {
        Self {
            reach: false,
            pick: false,
            last_goal_dist: f64::INFINITY,
            min_ee_obj: f64::INFINITY,
            evaluations: 0,
        }
    }
}

impl MetricTracker {
    pub fn update(&mut self, t: &Truth) {
        let d = dist(t.ee, t.obj);
        let closed = (t.finger[0] + t.finger[1]) / 2.0 < FINGERS_CLOSED_BELOW;
        self.reach |= d < REACH_DIST;
        self.pick |= closed && d < PICK_DIST;
        self.min_ee_obj = self.min_ee_obj.min(d);
        self.last_goal_dist = horizontal_dist(t.obj, t.goal);
        self.evaluations += 1;
    }

    pub fn result(&self) -> EpisodeResult {
        EpisodeResult {
            reach: self.reach,
            pick: self.pick,
            goal: self.last_goal_dist < GOAL_DIST,
            final_obj_goal_dist: self.last_goal_dist,
            min_ee_obj_dist: self.min_ee_obj,
            evaluations: self.evaluations,
        }
    }
}

/// A Bernoulli rate with its 95 % Wilson score interval (good at rates near 0 or 1, where the
/// normal approximation the paper's "+-" implies collapses to zero width).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    pub successes: u32,
    pub trials: u32,
    pub rate: f64,
    /// [low, high], fractions.
    pub ci95: [f64; 2],
    /// Half the interval's width, the "+-" of the paper's "mean +- half-width" form (the Wilson
    /// interval is not centred on the rate, so `ci95` is the exact statement).
    pub half_width: f64,
}

impl Rate {
    pub fn new(successes: u32, trials: u32) -> Self {
        let ci95 = wilson95(successes, trials);
        Self {
            successes,
            trials,
            rate: if trials == 0 {
                0.0
            } else {
                successes as f64 / trials as f64
            },
            ci95,
            half_width: (ci95[1] - ci95[0]) / 2.0,
        }
    }
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:6.2} % ({}/{}), 95 % CI [{:.2}, {:.2}] %",
            100.0 * self.rate,
            self.successes,
            self.trials,
            100.0 * self.ci95[0],
            100.0 * self.ci95[1]
        )
    }
}

/// Wilson score interval for `k` successes in `n` trials at 95 % (z = 1.959964).
pub fn wilson95(k: u32, n: u32) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    // At k = 0 and k = n the bounds are exactly 0 and 1; the formula leaves rounding dust.
    let lo = if k == 0.0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if k == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    [lo, hi]
}

/// Rates over many episodes of one skill.
#[derive(Debug, Clone, Copy, Default)]
pub struct Tally {
    pub trials: u32,
    pub reach: u32,
    pub pick: u32,
    pub goal: u32,
}

impl Tally {
    pub fn add(&mut self, r: &EpisodeResult) {
        self.trials += 1;
        self.reach += r.reach as u32;
        self.pick += r.pick as u32;
        self.goal += r.goal as u32;
    }

    /// (metric name, rate) in report order: reach, pick, then place or push.
    pub fn rates(&self, skill: Skill) -> Vec<(&'static str, Rate)> {
        let goal_name = match skill {
            Skill::PickPlace => "place",
            Skill::Push => "push",
        };
        vec![
            ("reach", Rate::new(self.reach, self.trials)),
            ("pick", Rate::new(self.pick, self.trials)),
            (goal_name, Rate::new(self.goal, self.trials)),
        ]
    }
}

/// The metrics the paper reports for a skill, in its column order (the paper's Table I; see
/// docs/expert_and_metrics.md, "The paper's results"): pushing has no pick column.
pub fn paper_metrics(skill: Skill) -> &'static [&'static str] {
    match skill {
        Skill::PickPlace => &["reach", "pick", "place"],
        Skill::Push => &["reach", "push"],
    }
}

/// The evaluation report's JSON form: `metrics.<name>.rate` and `.ci95`, fractions.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub trials: u32,
    pub seed: u64,
    pub steps: u32,
    pub metrics: std::collections::BTreeMap<&'static str, Rate>,
}

impl Report {
    pub fn new(scenario: &str, seed: u64, steps: u32, skill: Skill, tally: &Tally) -> Self {
        Self {
            scenario: scenario.to_string(),
            trials: tally.trials,
            seed,
            steps,
            metrics: tally.rates(skill).into_iter().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(ee: [f64; 3], obj: [f64; 3], goal: [f64; 3], finger: f64) -> Truth {
        Truth {
            ee,
            obj,
            goal,
            finger: [finger; 2],
            gripper: ee,
            other: None,
        }
    }

    #[test]
    fn reach_pick_place() {
        let mut m = MetricTracker::default();
        m.update(&truth(
            [0.0, 0.0, 0.5],
            [0.0, 0.0, 0.3],
            [0.5, 0.0, 0.3],
            0.05,
        ));
        assert!(!m.result().reach);
        m.update(&truth(
            [0.0, 0.0, 0.36],
            [0.0, 0.0, 0.3],
            [0.5, 0.0, 0.3],
            0.05,
        ));
        assert!(m.result().reach && !m.result().pick);
        // Close enough but fingers open: no pick.
        m.update(&truth(
            [0.0, 0.0, 0.31],
            [0.0, 0.0, 0.3],
            [0.5, 0.0, 0.3],
            0.05,
        ));
        assert!(!m.result().pick);
        m.update(&truth(
            [0.0, 0.0, 0.31],
            [0.0, 0.0, 0.3],
            [0.5, 0.0, 0.3],
            0.016,
        ));
        assert!(m.result().pick && !m.result().goal);
        m.update(&truth(
            [0.48, 0.0, 0.5],
            [0.47, 0.02, 0.3],
            [0.5, 0.0, 0.3],
            0.05,
        ));
        let r = m.result();
        assert!(r.goal, "{r:?}");
        assert_eq!(r.evaluations, 5);
        // Only the last step counts for place.
        m.update(&truth(
            [0.48, 0.0, 0.5],
            [0.2, 0.0, 0.3],
            [0.5, 0.0, 0.3],
            0.05,
        ));
        assert!(!m.result().goal);
    }

    #[test]
    fn wilson_reference_values() {
        // 95 % Wilson interval of 190/200 (reference: 0.9103 .. 0.9728).
        let [lo, hi] = wilson95(190, 200);
        assert!(
            (lo - 0.9103).abs() < 5e-4 && (hi - 0.9728).abs() < 5e-4,
            "{lo} {hi}"
        );
        assert_eq!(wilson95(0, 10)[0], 0.0);
        assert_eq!(wilson95(10, 10)[1], 1.0);
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
    }
}
