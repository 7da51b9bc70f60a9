//! Table-domain predicates on constructed configurations, the symbolic description, the policy state.

use std::f64::consts::FRAC_PI_2;

use vigil_envs::table::predicates::{
    aligned, beyondworkspace, describe, free, holds, incollisionzone, infront, inhand,
    inobstructionzone, inoperationalzone, inworkspace, nonblocking, on, under,
};
use vigil_envs::table::{
    Grasp, ObjectState, POLICY_FEATURES, POLICY_STATE_DIM, Pose3, TableState, policy_state,
};

fn bx(name: &str, x: f64, y: f64, bottom: f64) -> ObjectState {
    ObjectState::named_box(name, x, y, bottom, 0.0).unwrap()
}

#[test]
fn on_under_inhand_agree_with_constructed_scenes() {
    let table = ObjectState::table();
    let rack = ObjectState::rack(0.44, -0.33, FRAC_PI_2);
    let on_table = bx("red_box", 0.5, 0.1, 0.0);
    let on_rack = bx("blue_box", 0.44, -0.33, 0.16);
    let hovering = bx("yellow_box", 0.44, -0.33, 0.21);
    let beneath = bx("cyan_box", 0.44, -0.30, 0.0);
    assert!(on(&on_table, &table) && !on(&on_table, &rack));
    assert!(on(&on_rack, &rack) && !on(&on_rack, &table));
    assert!(!on(&hovering, &rack), "0.05 m above the rack is not on it");
    assert!(on(&beneath, &table) && under(&beneath, &rack) && !on(&beneath, &rack));
    assert!(!under(&on_rack, &rack) && !under(&on_table, &rack));
    assert!(on(&rack, &table));
    // In hand: its centre above 0.4 - half its height.
    let held = bx("red_box", 0.5, 0.1, 0.4 - 0.059 + 0.001 - 0.059);
    assert!(inhand(&held) && !on(&held, &table));
    assert!(!inhand(&on_table));
    // A box lying on its side on the table is still on it.
    let mut lying = on_table.clone();
    lying.pose = Pose3 {
        position: [0.5, 0.1, 0.025],
        rotation: [(FRAC_PI_2 / 2.0).sin(), 0.0, 0.0, (FRAC_PI_2 / 2.0).cos()],
    };
    assert!(on(&lying, &table) && lying.upright_dot() < 0.01);
}

#[test]
fn workspace_zones_and_sampling_predicates() {
    let at = |x: f64, y: f64| bx("red_box", x, y, 0.0);
    assert!(inworkspace(&at(0.45, 0.0)) && !inworkspace(&at(0.35, 0.0)));
    assert!(!inworkspace(&at(0.6, 0.4)) && beyondworkspace(&at(0.6, 0.4)));
    assert!(!beyondworkspace(&at(0.6, 0.3)));
    assert!(incollisionzone(&at(0.45, 0.0)) && !incollisionzone(&at(0.5, 0.0)));
    assert!(inoperationalzone(&at(0.55, 0.0)) && !inoperationalzone(&at(0.6, 0.0)));
    assert!(inobstructionzone(&at(0.58, 0.0)) && !inobstructionzone(&at(0.72, 0.0)));
    let near = bx("blue_box", 0.5, 0.0, 0.0);
    let far = bx("cyan_box", 0.7, 0.01, 0.0);
    let aside = bx("yellow_box", 0.6, 0.3, 0.0);
    assert!(infront(&near, &far) && !infront(&far, &near) && !infront(&aside, &far));
    // nonblocking(a, b): b is not on the way from the base to a.
    assert!(!nonblocking(&far, &near) && nonblocking(&near, &far) && nonblocking(&aside, &far));
    let rack = ObjectState::rack(0.44, -0.33, FRAC_PI_2);
    let behind_rack = bx("red_box", 0.75, -0.3, 0.0);
    let clear_of_rack = bx("red_box", 0.75, 0.2, 0.0);
    assert!(!nonblocking(&behind_rack, &rack) && nonblocking(&clear_of_rack, &rack));
    let state = TableState::new([near.clone(), far.clone(), aside.clone()]);
    assert!(free(&state, &aside) && free(&state, &near));
    let crowded = TableState::new([near.clone(), bx("cyan_box", 0.56, 0.0, 0.0)]);
    assert!(!free(&crowded, &near));
    // free keeps boxes 0.10 m from a rack in the workspace, 0.04 m from one beyond it; a box on the rack
    // is free of it, one under it is not.
    let by_rack = bx("red_box", 0.44 + 0.16 + 0.025 + 0.07, -0.33, 0.0);
    assert!(!free(
        &TableState::new([rack.clone(), by_rack.clone()]),
        &by_rack
    ));
    let far_rack = ObjectState::rack(0.78, 0.0, 0.0);
    let by_far_rack = bx("red_box", 0.78 - 0.11 - 0.025 - 0.07, 0.3, 0.0);
    assert!(free(
        &TableState::new([far_rack.clone(), by_far_rack.clone()]),
        &by_far_rack
    ));
    let on_rack = bx("red_box", 0.44, -0.33, 0.16);
    assert!(free(
        &TableState::new([rack.clone(), on_rack.clone()]),
        &on_rack
    ));
    let beneath = bx("red_box", 0.44, -0.33, 0.0);
    assert!(!free(
        &TableState::new([rack.clone(), beneath.clone()]),
        &beneath
    ));
    // The hook counts as its L shape: the hook is free of a box in its inner corner 5.5 cm from the
    // handle and 8.5 cm from the head, not of one 3.5 cm from the handle.
    let hook = ObjectState::hook(0.5, 0.0, 0.0);
    let in_corner = bx("red_box", 0.55, 0.1, 0.0);
    assert!(free(&TableState::new([hook.clone(), in_corner]), &hook));
    let touching = bx("red_box", 0.55, 0.08, 0.0);
    let crowded = TableState::new([hook.clone(), touching.clone()]);
    assert!(!free(&crowded, &hook));
    // As in the reference, a box on the table counts as "above" the 4 cm hook (min z > max z - 0.05),
    // so the box itself is free.
    assert!(free(&crowded, &touching));
    let mut turned = near.clone();
    turned.pose = Pose3::from_xyz_yaw(near.pose.position, 0.5);
    assert!(aligned(&near) && !aligned(&turned));
    assert!(holds(&state, "infront(blue_box, cyan_box)").unwrap());
    assert!(holds(&state, "on(blue box, table)").unwrap());
    assert!(holds(&state, "on(pink_box, table)").is_err());
    assert!(holds(&state, "levitating(blue_box)").is_err());
    assert!(holds(&state, "on(blue_box)").is_err());
}

#[test]
fn symbolic_description_lists_on_inhand_under() {
    let mut state = TableState::new([
        ObjectState::rack(0.44, -0.33, FRAC_PI_2),
        bx("red_box", 0.44, -0.33, 0.16),
        bx("cyan_box", 0.44, -0.25, 0.0),
        ObjectState::hook(0.5, 0.2, 0.0),
    ]);
    state.objects[4].pose.position[2] = 0.4;
    state.grasp = Some(Grasp {
        object: "hook".into(),
        gripper_from_object: Pose3::IDENTITY,
    });
    assert_eq!(
        describe(&state),
        [
            "inhand(hook)",
            "on(rack, table)",
            "on(red_box, rack)",
            "on(cyan_box, table)",
            "under(cyan_box, rack)"
        ]
    );
}

#[test]
fn policy_state_puts_arguments_first_and_is_normalised() {
    let state = TableState::new([
        ObjectState::rack(0.44, -0.33, FRAC_PI_2),
        bx("red_box", 0.5, 0.1, 0.0),
        ObjectState::hook(0.6, 0.2, 0.0),
    ]);
    let s = policy_state(&state, &["hook", "red_box"]);
    assert_eq!(s.len(), POLICY_STATE_DIM);
    assert!(s.iter().all(|v| (-0.5..=0.5).contains(v)));
    let row = |i: usize| &s[i * POLICY_FEATURES..(i + 1) * POLICY_FEATURES];
    // Row 0: the gripper at (0.4, 0, 0.4): x -> (0.4 + 0.3) / 1.2 - 0.5.
    assert!((row(0)[0] - (0.7 / 1.2 - 0.5)).abs() < 1e-12);
    // Row 1: the hook (its head/handle features are set), row 2: the red box, row 3: the rack.
    assert!(row(1)[9] > -0.5 && row(1)[10] > -0.5);
    assert!((row(2)[0] - (0.8 / 1.2 - 0.5)).abs() < 1e-12);
    assert!((row(3)[1] - (0.17 - 0.5)).abs() < 1e-12);
    // Rows 4..8 are zero.
    assert!(s[4 * POLICY_FEATURES..].iter().all(|v| *v == 0.0));
}
