//! The paper's second experiment, as far as it goes: the hand is turned to a
//! block's edge before the blind descent, and that is what makes grasps
//! hold; a block put down off the tower's centre falls.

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
    assert!(
        count(&offset, "toppled") >= 5,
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
