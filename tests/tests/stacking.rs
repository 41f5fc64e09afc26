//! The paper's second experiment: towers of three from random layouts; the
//! hand is turned to a block's edge before the blind descent, and that is
//! what makes grasps hold; a block put down off the tower's centre falls.

mod common;

use uvs_experiments::summary::Summary;

fn count(s: &Summary, outcome: &str) -> usize {
    s.groups[0].outcomes.get(outcome).copied().unwrap_or(0)
}

#[test]
fn turning_the_hand_to_the_edge_makes_grasps_hold_and_without_it_they_miss() {
    let aligned = common::run_shipped("paper-stacking.toml", &["trials=10"]);
    let unturned = common::run_shipped(
        "paper-stacking.toml",
        &["trials=10", "task.align_yaw=false"],
    );
    // Blocks lie at any yaw; unturned fingers meet a face within the grasp
    // tolerance (10 degrees either way of 90) only by chance.
    let outcomes = |s: &Summary| format!("{:?}", s.groups[0].outcomes);
    assert!(
        count(&unturned, "missed-grasp") >= 6,
        "unturned: {}",
        outcomes(&unturned)
    );
    assert!(
        count(&aligned, "missed-grasp") <= 1,
        "aligned: {}",
        outcomes(&aligned)
    );
    assert!(aligned.groups[0].moves_per_block.is_some());
}

#[test]
fn blocks_put_down_off_the_towers_centre_topple() {
    // 0.7 block heights sideways: 28 mm off a 40 mm block's centre, beyond
    // the 12 mm the sim lets a block rest.
    let offset = common::run_shipped(
        "paper-stacking.toml",
        &["trials=10", "task.place_offset=0.7"],
    );
    let centred = common::run_shipped("paper-stacking.toml", &["trials=10"]);
    let outcomes = |s: &Summary| format!("{:?}", s.groups[0].outcomes);
    // Set down that far off, a block topples, or the fingertip over the
    // tower's top hits it on the way down: nearly every trial fails.
    assert!(
        count(&offset, "toppled") + count(&offset, "collided") >= 8,
        "offset: {}",
        outcomes(&offset)
    );
    assert!(
        count(&centred, "toppled") + 3 <= count(&offset, "toppled"),
        "centred: {}; offset: {}",
        outcomes(&centred),
        outcomes(&offset)
    );
}

#[test]
fn most_layouts_end_in_a_tower_of_three() {
    let s = common::run_shipped("paper-stacking.toml", &["trials=20"]);
    let g = &s.groups[0];
    let towers = g.succeeded;
    // Measured: 20 of these 20 (100 of the first 100) with RLS; the issue's
    // aim is 95 %.
    assert!(towers >= 17, "{towers} towers of 20: {:?}", g.outcomes);
    // A tower is scored on the simulator's truth: all three blocks, resting
    // on each other within the sim's tolerance.
    assert!(g.final_error_mm.median < 12.0, "{:?}", g.final_error_mm);
    // J's error is measured against the truth for the motors the estimate
    // covers (the position motors; the wrist yaw is turned on its own).
    for (when, e) in [
        ("first", g.jacobian_error_first),
        ("last", g.jacobian_error_last),
    ] {
        assert!(e.is_finite() && e < 1.0, "J error at the {when} move: {e}");
    }
}
