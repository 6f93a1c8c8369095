//! Seeded episode layouts: where objects, pads and distractors start, which object goes to which
//! goal, and the gripper's start offset (docs/scene.md, Scene and Control interface).
//!
//! Items are placed on a jittered 4 x 7 grid over the spawn area; a cell is accepted only if the
//! item keeps clear of everything placed before it. Task objects keep a wider clearance along y,
//! the axis the open fingers straddle, so the expert's descent never lands a finger on a
//! neighbour. All draws come from one [`SplitMix64`] seeded with the episode seed.

use crate::geometry::*;
use crate::rng::SplitMix64;
use crate::scenario::{kit, Kit, Scenario};

/// Jitter of an item around its grid cell centre (x, y half-ranges).
const JITTER: [f64; 2] = [0.015, 0.02];
/// Free space kept between any two footprints.
const GAP: f64 = 0.005;
/// Half-extent along y of the open fingers (outer faces), measured from the grip site.
const OPEN_FINGER_REACH_Y: f64 = FINGER_OFFSET + FINGER_RANGE[1] + FINGER_HALF[1];
/// How many distractors FG:Clutter adds (inclusive range).
const CLUTTER_COUNT: [u64; 2] = [3, 6];

/// A distractor of the FG:Clutter pool: its MJCF geom, footprint half-extents and resting height.
#[derive(Debug, Clone, Copy)]
pub struct ClutterShape {
    pub geom_type: &'static str,
    pub size: [f64; 3],
    pub half: [f64; 2],
    pub rest_z: f64,
}

/// The distractor pool; a scene holds all of them, an episode uses a random subset.
pub const CLUTTER_POOL: [ClutterShape; 6] = [
    ClutterShape {
        geom_type: "cylinder",
        size: [0.022, 0.03, 0.0],
        half: [0.022, 0.022],
        rest_z: 0.03,
    },
    ClutterShape {
        geom_type: "sphere",
        size: [0.024, 0.0, 0.0],
        half: [0.024, 0.024],
        rest_z: 0.024,
    },
    ClutterShape {
        geom_type: "box",
        size: [0.035, 0.015, 0.02],
        half: [0.035, 0.035],
        rest_z: 0.02,
    },
    ClutterShape {
        geom_type: "ellipsoid",
        size: [0.03, 0.02, 0.018],
        half: [0.03, 0.03],
        rest_z: 0.018,
    },
    ClutterShape {
        geom_type: "cylinder",
        size: [0.015, 0.045, 0.0],
        half: [0.015, 0.015],
        rest_z: 0.045,
    },
    ClutterShape {
        geom_type: "box",
        size: [0.02, 0.02, 0.04],
        half: [0.028, 0.028],
        rest_z: 0.04,
    },
];

/// Which object must end on which goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct TaskSpec {
    pub object: usize,
    pub goal: usize,
}

impl TaskSpec {
    /// All tasks of a scenario with `count` objects and goals, in a fixed order.
    pub fn all(count: usize) -> impl Iterator<Item = TaskSpec> {
        (0..count).flat_map(move |object| (0..count).map(move |goal| TaskSpec { object, goal }))
    }
}

/// One distractor in an episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClutterItem {
    pub pool_index: usize,
    pub xy: [f64; 2],
    pub yaw: f64,
    pub rgb: [f32; 3],
}

/// Start positions of everything on the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// xy of task objects 0..count.
    pub objects: Vec<[f64; 2]>,
    /// xy of goals 0..count.
    pub goals: Vec<[f64; 2]>,
    pub clutter: Vec<ClutterItem>,
    /// Added to the gripper's start pose.
    pub start_offset: [f64; 3],
}

/// A fully specified episode: reproducible from `(scenario, seed, task)`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSpec {
    pub scenario: Scenario,
    pub seed: u64,
    pub layout: Layout,
    pub task: TaskSpec,
}

impl EpisodeSpec {
    /// Layout and task both drawn from `seed`.
    pub fn from_seed(scenario: Scenario, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let kit = kit(scenario);
        let layout = sample_layout(&kit, &mut rng);
        let task = TaskSpec {
            object: rng.below(kit.count as u64) as usize,
            goal: rng.below(kit.count as u64) as usize,
        };
        Self {
            scenario,
            seed,
            layout,
            task,
        }
    }

    /// Layout drawn from `seed`, task given (the recorder balances tasks this way).
    pub fn with_task(scenario: Scenario, seed: u64, task: TaskSpec) -> Self {
        Self {
            task,
            ..Self::from_seed(scenario, seed)
        }
    }
}

/// An axis-aligned footprint on the table.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    centre: [f64; 2],
    half: [f64; 2],
}

impl Footprint {
    fn clear_of(&self, other: &Footprint) -> bool {
        (0..2)
            .any(|a| (self.centre[a] - other.centre[a]).abs() >= self.half[a] + other.half[a] + GAP)
    }
}

fn cell_centre(cell: usize) -> [f64; 2] {
    let (ix, iy) = (cell % GRID[0], cell / GRID[0]);
    let w = (SPAWN_X[1] - SPAWN_X[0]) / GRID[0] as f64;
    let h = (SPAWN_Y[1] - SPAWN_Y[0]) / GRID[1] as f64;
    [
        SPAWN_X[0] + w * (ix as f64 + 0.5),
        SPAWN_Y[0] + h * (iy as f64 + 0.5),
    ]
}

/// Places items of the given half-extents one by one, each in the first free cell of a shuffled
/// grid where it keeps clear of the items before it; `None` if some item found no such cell.
fn place_all(halves: &[[f64; 2]], rng: &mut SplitMix64) -> Option<Vec<[f64; 2]>> {
    let n_cells = GRID[0] * GRID[1];
    let mut cells: Vec<usize> = (0..n_cells).collect();
    for i in (1..n_cells).rev() {
        cells.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut placed: Vec<Footprint> = Vec::with_capacity(halves.len());
    for &half in halves {
        let mut spot = None;
        for (k, &cell) in cells.iter().enumerate() {
            let c = cell_centre(cell);
            let centre = [
                c[0] + rng.uniform(-JITTER[0], JITTER[0]),
                c[1] + rng.uniform(-JITTER[1], JITTER[1]),
            ];
            let fp = Footprint { centre, half };
            if placed.iter().all(|p| p.clear_of(&fp)) {
                spot = Some((k, fp));
                break;
            }
        }
        let (k, fp) = spot?;
        cells.remove(k);
        placed.push(fp);
    }
    Some(placed.into_iter().map(|p| p.centre).collect())
}

fn random_colour(rng: &mut SplitMix64) -> [f32; 3] {
    let h = rng.next_f64() * 6.0;
    let s = rng.uniform(0.3, 0.9);
    let v = rng.uniform(0.4, 0.95);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [(r + m) as f32, (g + m) as f32, (b + m) as f32]
}

fn sample_layout(kit: &Kit, rng: &mut SplitMix64) -> Layout {
    let object_half = kit.object.half_extents();
    // A task object keeps the open fingers' span clear along y (pick-and-place only: pushing
    // approaches with closed fingers from behind).
    let keep_out = match kit.skill {
        crate::scenario::Skill::PickPlace => {
            [object_half[0].max(FINGER_HALF[2]), OPEN_FINGER_REACH_Y]
        }
        crate::scenario::Skill::Push => [object_half[0], object_half[1]],
    };
    let n_clutter = if kit.clutter {
        (CLUTTER_COUNT[0] + rng.below(CLUTTER_COUNT[1] - CLUTTER_COUNT[0] + 1)) as usize
    } else {
        0
    };
    let mut pool: Vec<usize> = (0..CLUTTER_POOL.len()).collect();
    for i in (1..pool.len()).rev() {
        pool.swap(i, rng.below(i as u64 + 1) as usize);
    }
    pool.truncate(n_clutter);

    let mut halves = Vec::new();
    halves.extend(std::iter::repeat_n(kit.goal.footprint(), kit.count));
    halves.extend(std::iter::repeat_n(keep_out, kit.count));
    halves.extend(pool.iter().map(|&i| CLUTTER_POOL[i].half));
    // Rejection sampling: a layout with no room left for some item is drawn again (rare: at most
    // ten items on 28 cells).
    let spots = loop {
        if let Some(spots) = place_all(&halves, rng) {
            break spots;
        }
    };
    let goals = spots[..kit.count].to_vec();
    let objects = spots[kit.count..2 * kit.count].to_vec();
    let clutter = pool
        .iter()
        .zip(&spots[2 * kit.count..])
        .map(|(&pool_index, &xy)| ClutterItem {
            pool_index,
            xy,
            yaw: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
            rgb: random_colour(rng),
        })
        .collect();
    let start_offset = [(); 3].map(|_| rng.uniform(-START_JITTER, START_JITTER));
    Layout {
        objects,
        goals,
        clutter,
        start_offset,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_episode() {
        for s in Scenario::ALL {
            assert_eq!(EpisodeSpec::from_seed(s, 11), EpisodeSpec::from_seed(s, 11));
        }
        assert_ne!(
            EpisodeSpec::from_seed(Scenario::Goal2Cube2Pick, 1).layout,
            EpisodeSpec::from_seed(Scenario::Goal2Cube2Pick, 2).layout
        );
    }

    #[test]
    fn items_inside_spawn_area_and_apart() {
        for s in Scenario::ALL {
            let k = kit(s);
            for seed in 0..300 {
                let e = EpisodeSpec::from_seed(s, seed);
                assert_eq!(e.layout.objects.len(), k.count);
                assert_eq!(e.layout.goals.len(), k.count);
                assert!(e.task.object < k.count && e.task.goal < k.count);
                let all: Vec<[f64; 2]> = e
                    .layout
                    .objects
                    .iter()
                    .chain(&e.layout.goals)
                    .copied()
                    .chain(e.layout.clutter.iter().map(|c| c.xy))
                    .collect();
                for p in &all {
                    assert!(
                        (SPAWN_X[0]..=SPAWN_X[1]).contains(&p[0]),
                        "{s} seed {seed}: {p:?}"
                    );
                    assert!(
                        (SPAWN_Y[0]..=SPAWN_Y[1]).contains(&p[1]),
                        "{s} seed {seed}: {p:?}"
                    );
                }
                for (i, a) in all.iter().enumerate() {
                    for b in &all[i + 1..] {
                        let d = (a[0] - b[0]).abs().max((a[1] - b[1]).abs());
                        assert!(d > 0.04, "{s} seed {seed}: overlapping items {a:?} {b:?}");
                    }
                }
                if k.clutter {
                    assert!((3..=6).contains(&e.layout.clutter.len()));
                } else {
                    assert!(e.layout.clutter.is_empty());
                }
            }
        }
    }

    #[test]
    fn tasks_enumerate_all_pairs() {
        assert_eq!(TaskSpec::all(2).count(), 4);
        assert_eq!(
            TaskSpec::all(1).collect::<Vec<_>>(),
            vec![TaskSpec { object: 0, goal: 0 }]
        );
    }
}
