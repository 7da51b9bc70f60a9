//! Table-domain primitives: each succeeds with a hand-chosen action in a hand-made scene and fails in each
//! documented way; execution is deterministic.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use vigil_envs::table::predicates::{inhand, on, under};
use vigil_envs::table::{
    Failure, ObjectState, Primitive, PrimitiveResult, TableConfig, TableEnv, TableState,
};

fn bx(name: &str, x: f64, y: f64) -> ObjectState {
    ObjectState::named_box(name, x, y, 0.0, 0.0).unwrap()
}

fn p(text: &str) -> Primitive {
    Primitive::parse(text).unwrap()
}

/// Normalised action for a wanted parameter value in `[lo, hi]`.
fn norm(v: f64, lo: f64, hi: f64) -> f64 {
    2.0 * (v - lo) / (hi - lo) - 1.0
}

/// Pick theta = 0 (fingers close along the object's y axis).
const PICK_THETA_0: f64 = -0.5;

fn run(env: &mut TableEnv, text: &str, action: [f64; 4]) -> PrimitiveResult {
    let r = env.execute(&p(text), &action);
    eprintln!(
        "{text} {action:?} -> success {} {:?} ({} steps)",
        r.success, r.failure, r.physics_steps
    );
    r
}

fn packing_scene() -> TableState {
    TableState::new([
        ObjectState::rack(0.44, -0.33, FRAC_PI_2),
        bx("red_box", 0.5, 0.1),
        bx("yellow_box", 0.62, 0.1),
    ])
}

#[test]
fn pick_then_place_on_rack_and_table() {
    let mut env = TableEnv::new(TableConfig::default(), packing_scene());
    let r = run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]);
    assert!(r.success, "{:?}", r.failure);
    assert_eq!(r.reward, 1.0);
    let red = r.state.object("red_box").unwrap();
    assert!(inhand(red), "red at {:?}", red.pose);
    // Onto the rack's centre, 1 cm above its top.
    let r = run(
        &mut env,
        "place(red_box, rack)",
        [0.0, 0.0, norm(0.01, 0.0, 0.1), PICK_THETA_0],
    );
    assert!(r.success, "{:?}", r.failure);
    let s = &r.state;
    assert!(on(s.object("red_box").unwrap(), s.object("rack").unwrap()));
    assert_eq!(s.held(), None);
    // Pick it again and put it on the table.
    assert!(run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]).success);
    let r = run(
        &mut env,
        "place(red_box, table)",
        [
            norm(0.55, 0.28, 0.7),
            norm(-0.1, -0.45, 0.45),
            norm(0.005, 0.0, 0.1),
            PICK_THETA_0,
        ],
    );
    assert!(r.success, "{:?}", r.failure);
    let red = r.state.object("red_box").unwrap();
    assert!(on(red, r.state.object("table").unwrap()));
    assert!(
        (red.pose.position[0] - 0.55).abs() < 0.01 && (red.pose.position[1] + 0.1).abs() < 0.01
    );
}

fn hook_scene(extra: ObjectState) -> TableState {
    TableState::new([ObjectState::hook(0.55, 0.25, 0.0), extra])
}

/// Picks the hook on its handle 0.1 m from its centre, 0.02 m off the axis, fingers across the handle.
fn pick_hook(env: &mut TableEnv) {
    let r = run(env, "pick(hook)", [-0.5, 0.15, 0.0, PICK_THETA_0]);
    assert!(r.success, "{:?}", r.failure);
}

#[test]
fn pull_brings_a_box_into_the_workspace() {
    let mut env = TableEnv::new(
        TableConfig::default(),
        hook_scene(bx("blue_box", 0.75, 0.0)),
    );
    pick_hook(&mut env);
    let r = run(
        &mut env,
        "pull(blue_box, hook)",
        [-1.0, norm(-0.3, -0.4, -0.1), -1.0, 0.0],
    );
    eprintln!("blue {:?}", r.state.object("blue_box").unwrap().pose);
    assert!(r.success, "{:?}", r.failure);
    assert_eq!(r.state.held(), Some("hook"));
}

#[test]
fn push_puts_a_box_under_the_rack() {
    let state = TableState::new([
        ObjectState::hook(0.55, 0.25, 0.0),
        ObjectState::rack(0.78, 0.0, 0.0),
        bx("cyan_box", 0.55, 0.0),
    ]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    pick_hook(&mut env);
    let r = run(
        &mut env,
        "push(cyan_box, hook, rack)",
        [-1.0, norm(0.3, 0.1, 0.4), -1.0, 0.0],
    );
    eprintln!("cyan {:?}", r.state.object("cyan_box").unwrap().pose);
    assert!(r.success, "{:?}", r.failure);
    let s = &r.state;
    assert!(under(
        s.object("cyan_box").unwrap(),
        s.object("rack").unwrap()
    ));
}

#[test]
fn symbolically_invalid_calls_fail_without_moving_anything() {
    let mut env = TableEnv::new(TableConfig::default(), packing_scene());
    let before = env.state().clone();
    let cases = [
        ("pick(table)", "invalid_argument"),
        ("pick(rack)", "invalid_argument"),
        ("pick(green_box)", "unknown_object"),
        ("place(red_box, table)", "not_in_hand"),
        ("pull(red_box, hook)", "unknown_object"),
        ("pull(red_box, rack)", "invalid_argument"),
    ];
    for (text, kind) in cases {
        let r = run(&mut env, text, [0.0; 4]);
        assert!(!r.success && r.reward == 0.0, "{text}");
        let f = serde_json::to_value(r.failure.as_ref().unwrap()).unwrap();
        assert_eq!(f["kind"], kind, "{text}: {f}");
        assert_eq!(r.physics_steps, 0);
        assert_eq!(env.state(), &before, "{text} changed the state");
    }
    let r = run(&mut env, "pick(red_box)", [f64::NAN, 0.0, 0.0, 0.0]);
    assert!(matches!(r.failure, Some(Failure::InvalidAction { .. })));
    // Holding something: a second pick is refused.
    assert!(run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]).success);
    let r = run(&mut env, "pick(yellow_box)", [0.0, 0.0, 0.0, PICK_THETA_0]);
    assert!(matches!(r.failure, Some(Failure::HandOccupied { ref held }) if held == "red_box"));
    let r = run(&mut env, "place(yellow_box, table)", [0.0; 4]);
    assert!(matches!(r.failure, Some(Failure::NotInHand { .. })));
    assert!(Primitive::parse("lift(red_box)").is_err());
    assert!(Primitive::parse("place(red_box)").is_err());
}

#[test]
fn pick_fails_out_of_reach_on_a_miss_and_on_collision() {
    // Out of reach: x < 0.40.
    let state = TableState::new([bx("red_box", 0.3, 0.0), bx("blue_box", 0.55, 0.2)]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    let r = run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]);
    assert!(
        matches!(r.failure, Some(Failure::OutOfReach { .. })),
        "{:?}",
        r.failure
    );
    // A grasp 0.1 m off the box misses.
    let r = run(&mut env, "pick(blue_box)", [0.5, 0.0, 0.0, PICK_THETA_0]);
    assert!(
        matches!(r.failure, Some(Failure::GraspMissed { .. })),
        "{:?}",
        r.failure
    );
    assert_eq!(r.state.held(), None);
    // Fingers closing along the hook's handle cannot grasp it.
    let mut env = TableEnv::new(
        TableConfig::default(),
        hook_scene(bx("blue_box", 0.75, 0.0)),
    );
    let r = run(
        &mut env,
        "pick(hook)",
        [-0.5, 0.0, 0.0, norm(FRAC_PI_2, -FRAC_PI_4, 3.0 * FRAC_PI_4)],
    );
    assert!(
        matches!(r.failure, Some(Failure::GraspMissed { .. })),
        "{:?}",
        r.failure
    );
    // Lifting the red box lifts the yellow box standing on it: a non-argument object moved.
    let state = TableState::new([
        bx("red_box", 0.5, 0.1),
        ObjectState::named_box("yellow_box", 0.5, 0.1, 0.118, 0.0).unwrap(),
    ]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    let r = run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]);
    assert!(
        matches!(r.failure, Some(Failure::Collision { ref object, .. }) if object == "yellow_box"),
        "{:?}",
        r.failure
    );
}

#[test]
fn place_fails_when_dropped_or_out_of_reach() {
    let mut env = TableEnv::new(TableConfig::default(), packing_scene());
    assert!(run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]).success);
    let holding = env.clone();
    // Released 0.1 m above the rack: it falls more than 0.05 m.
    let r = run(
        &mut env,
        "place(red_box, rack)",
        [0.0, 0.0, 1.0, PICK_THETA_0],
    );
    assert!(
        matches!(r.failure, Some(Failure::Dropped { .. })),
        "{:?}",
        r.failure
    );
    // The table's far corner is outside the workspace.
    let mut env = holding.clone();
    let r = run(
        &mut env,
        "place(red_box, table)",
        [1.0, 1.0, -1.0, PICK_THETA_0],
    );
    assert!(
        matches!(r.failure, Some(Failure::OutOfReach { .. })),
        "{:?}",
        r.failure
    );
    assert_eq!(r.state.held(), Some("red_box"));
    // Lowering the red box onto the yellow one pushes it: collision.
    let mut env = holding;
    let r = run(
        &mut env,
        "place(red_box, table)",
        [
            norm(0.62, 0.28, 0.7),
            norm(0.1, -0.45, 0.45),
            -1.0,
            PICK_THETA_0,
        ],
    );
    assert!(
        matches!(r.failure, Some(Failure::Collision { ref object, .. }) if object == "yellow_box"),
        "{:?}",
        r.failure
    );
}

#[test]
fn pull_fails_on_collision_reach_progress_and_tipping() {
    let pull = [-1.0, norm(-0.3, -0.4, -0.1), -1.0, 0.0];
    // A yellow box in the head's way.
    let state = TableState::new([
        ObjectState::hook(0.55, 0.25, 0.0),
        bx("blue_box", 0.75, 0.0),
        bx("yellow_box", 0.62, 0.06),
    ]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    pick_hook(&mut env);
    let r = run(&mut env, "pull(blue_box, hook)", pull);
    assert!(
        matches!(r.failure, Some(Failure::Collision { ref object, .. }) if object == "yellow_box"),
        "{:?}",
        r.failure
    );
    // Too far: the reach point is beyond the lift radius.
    let mut env = TableEnv::new(
        TableConfig::default(),
        hook_scene(bx("blue_box", 0.85, 0.4)),
    );
    pick_hook(&mut env);
    let r = run(&mut env, "pull(blue_box, hook)", [1.0, 1.0, 0.0, 0.0]);
    assert!(
        matches!(r.failure, Some(Failure::OutOfReach { .. })),
        "{:?}",
        r.failure
    );
    // Reaching only 0.1 m short of the box's centre and pulling 0.1 m never touches it.
    let mut env = TableEnv::new(TableConfig::default(), hook_scene(bx("blue_box", 0.6, 0.0)));
    pick_hook(&mut env);
    let r = run(&mut env, "pull(blue_box, hook)", [0.0, 1.0, -1.0, 0.0]);
    assert!(
        matches!(r.failure, Some(Failure::InsufficientProgress { .. })),
        "{:?}",
        r.failure
    );
    // Pulling high on the tall box (hook at 0.09 m) tips it over.
    let config = TableConfig {
        hook_height_m: 0.09,
        ..TableConfig::default()
    };
    let mut env = TableEnv::new(config, hook_scene(bx("blue_box", 0.75, 0.0)));
    pick_hook(&mut env);
    let r = run(&mut env, "pull(blue_box, hook)", pull);
    assert!(
        matches!(r.failure, Some(Failure::NotUpright { .. })),
        "{:?}",
        r.failure
    );
}

fn push_scene() -> TableEnv {
    let state = TableState::new([
        ObjectState::hook(0.55, 0.25, 0.0),
        ObjectState::rack(0.78, 0.0, 0.0),
        bx("cyan_box", 0.55, 0.0),
    ]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    pick_hook(&mut env);
    env
}

#[test]
fn push_fails_when_the_rack_moves_or_the_box_stops_short() {
    // The head sweeps into a rack leg.
    let mut env = push_scene();
    let r = run(
        &mut env,
        "push(cyan_box, hook, rack)",
        [-1.0, norm(0.3, 0.1, 0.4), 1.0, 0.0],
    );
    assert!(
        matches!(r.failure, Some(Failure::RackMoved { .. })),
        "{:?}",
        r.failure
    );
    // A short push moves the box but not under the rack.
    let mut env = push_scene();
    let r = run(
        &mut env,
        "push(cyan_box, hook, rack)",
        [-1.0, norm(0.15, 0.1, 0.4), -1.0, 0.0],
    );
    assert!(
        matches!(r.failure, Some(Failure::NotUnder { .. })),
        "{:?}",
        r.failure
    );
}

#[test]
fn execution_is_deterministic() {
    let run_plan = || {
        let mut env = push_scene();
        let r = env.execute(&p("push(cyan_box, hook, rack)"), &[-1.0, 0.3, -1.0, 0.1]);
        (r, env.state().clone())
    };
    assert_eq!(run_plan(), run_plan());
}

#[test]
fn state_round_trips_and_rebuilding_from_it_leaves_a_resting_scene_at_rest() {
    let mut env = TableEnv::new(TableConfig::default(), packing_scene());
    assert!(run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]).success);
    let held = env.state().clone();
    let json = serde_json::to_string(&held).unwrap();
    let back: TableState = serde_json::from_str(&json).unwrap();
    assert_eq!(back, held);
    // The world is rebuilt from the deserialised state with the red box in hand, the box is put down far
    // from everything, and the state is read back: the resting objects stay within a millimetre.
    let mut env = TableEnv::new(TableConfig::default(), back);
    let r = run(
        &mut env,
        "place(red_box, table)",
        [0.9, 0.9, -1.0, PICK_THETA_0],
    );
    let before = held.object("rack").unwrap();
    let after = r.state.object("rack").unwrap();
    assert!(
        before.pose.distance_to(&after.pose) < 1e-3,
        "{:?}",
        after.pose
    );
    let y0 = held.object("yellow_box").unwrap();
    let y1 = r.state.object("yellow_box").unwrap();
    assert!(y0.pose.distance_to(&y1.pose) < 1e-3, "{:?}", y1.pose);
}

#[test]
fn place_fails_when_the_box_lands_on_the_hook_and_falls_over() {
    let state = TableState::new([ObjectState::hook(0.55, -0.2, 0.0), bx("red_box", 0.5, 0.1)]);
    let mut env = TableEnv::new(TableConfig::default(), state);
    assert!(run(&mut env, "pick(red_box)", [0.0, 0.0, 0.0, PICK_THETA_0]).success);
    // Released 4.5 cm up over the edge of the hook's handle (0.04 m high): the tall box tips over.
    let r = run(
        &mut env,
        "place(red_box, table)",
        [
            norm(0.55, 0.28, 0.7),
            norm(-0.17, -0.45, 0.45),
            norm(0.045, 0.0, 0.1),
            PICK_THETA_0,
        ],
    );
    assert!(
        matches!(r.failure, Some(Failure::NotUpright { .. })),
        "{:?}",
        r.failure
    );
}

#[test]
fn push_fails_when_the_box_tips_over() {
    // Pushing the tall red box near its top (hook at 0.1 m) tips it.
    let config = TableConfig {
        hook_height_m: 0.1,
        ..TableConfig::default()
    };
    let state = TableState::new([
        ObjectState::hook(0.55, 0.25, 0.0),
        ObjectState::rack(0.78, 0.0, 0.0),
        bx("red_box", 0.55, 0.0),
    ]);
    let mut env = TableEnv::new(config, state);
    pick_hook(&mut env);
    let r = run(
        &mut env,
        "push(red_box, hook, rack)",
        [-1.0, norm(0.3, 0.1, 0.4), -1.0, 0.0],
    );
    assert!(
        matches!(r.failure, Some(Failure::NotUpright { .. })),
        "{:?}",
        r.failure
    );
}
