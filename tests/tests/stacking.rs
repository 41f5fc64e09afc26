//! The paper's second experiment, as far as it goes: the hand is turned to a
//! block's edge before the blind descent, and that is what makes grasps hold.

mod common;

#[test]
fn turning_the_hand_to_the_edge_makes_grasps_hold_and_without_it_they_miss() {
    let aligned = common::run_shipped("paper-stacking.toml", &["trials=10"]);
    let unturned = common::run_shipped(
        "paper-stacking.toml",
        &["trials=10", "task.align_yaw=false"],
    );
    let missed = |s: &uvs_experiments::summary::Summary| {
        s.groups[0]
            .outcomes
            .get("missed-grasp")
            .copied()
            .unwrap_or(0)
    };
    // Blocks lie at any yaw; unturned fingers meet a face within the grasp
    // tolerance (10 degrees either way of 90) only by chance.
    assert!(
        missed(&unturned) >= 6,
        "unturned: {:?}",
        unturned.groups[0].outcomes
    );
    assert!(
        missed(&aligned) <= 1,
        "aligned: {:?}",
        aligned.groups[0].outcomes
    );
    assert_eq!(aligned.groups[0].collisions, 0);
    assert!(aligned.groups[0].moves_per_block.is_some());
}
