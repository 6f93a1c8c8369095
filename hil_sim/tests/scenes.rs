//! Every scenario compiles, places its objects and goals inside the spawn area on the table,
//! and renders a non-trivial frame.

use hil_sim::camera::Camera;
use hil_sim::geometry::{SPAWN_X, SPAWN_Y, TABLE_Z};
use hil_sim::layout::EpisodeSpec;
use hil_sim::scenario::{kit, Scenario};
use hil_sim::sim::Sim;

#[test]
fn every_scenario_places_items_inside_the_spawn_area() {
    for scenario in Scenario::ALL {
        let mut sim = Sim::new(scenario).expect("scene compiles");
        for seed in 0..5 {
            sim.reset(&EpisodeSpec::from_seed(scenario, seed));
            let (objects, goals) = sim.item_positions();
            assert_eq!(objects.len(), kit(scenario).count);
            assert_eq!(goals.len(), kit(scenario).count);
            for p in objects.iter().chain(&goals) {
                assert!(
                    (SPAWN_X[0]..=SPAWN_X[1]).contains(&p[0]),
                    "{scenario} seed {seed}: x {p:?}"
                );
                assert!(
                    (SPAWN_Y[0]..=SPAWN_Y[1]).contains(&p[1]),
                    "{scenario} seed {seed}: y {p:?}"
                );
                // Resting on the table after the ten settle steps, not fallen or launched.
                assert!(
                    (TABLE_Z - 0.001..TABLE_Z + 0.06).contains(&p[2]),
                    "{scenario} seed {seed}: z {p:?}"
                );
            }
        }
    }
}

#[test]
fn every_scenario_renders() {
    for scenario in Scenario::ALL {
        let mut sim = Sim::new(scenario).unwrap();
        sim.reset(&EpisodeSpec::from_seed(scenario, 1));
        let mut cam = Camera::new(&sim, 64).unwrap();
        let rgb = cam.render(&mut sim).unwrap();
        assert_eq!(rgb.len(), 64 * 64 * 3);
        let distinct: std::collections::HashSet<&[u8]> = rgb.chunks(3).collect();
        assert!(
            distinct.len() > 50,
            "{scenario}: only {} colours",
            distinct.len()
        );
        // Upright: the top rows show the wall, the bottom rows the floor (brownish, red > blue).
        let row_mean = |r: usize, c: usize| {
            rgb[r * 64 * 3..(r + 1) * 64 * 3]
                .iter()
                .skip(c)
                .step_by(3)
                .map(|&v| v as f64)
                .sum::<f64>()
                / 64.0
        };
        assert!(
            row_mean(63, 0) > row_mean(63, 2),
            "{scenario}: bottom row is not the floor"
        );
    }
}
