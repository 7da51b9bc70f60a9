//! Held states from real picks, the grasp region, and the hook's handedness against the reference.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use rand::Rng as _;
use vigil_envs::table::held::{
    HeldConfig, PickProposal, grasp_region, pick_in_scene, sample_held_state,
};
use vigil_envs::table::predicates::{holds, inhand};
use vigil_envs::table::sampler::SamplerConfig;
use vigil_envs::table::{
    HOOK_HANDLE_Y, ObjectState, POLICY_FEATURES, Primitive, TableConfig, TableState, execute,
    policy_state,
};

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| (*x).to_owned()).collect()
}

#[test]
fn held_states_come_from_real_picks_and_are_deterministic() {
    let table = TableConfig::default();
    let spec = s(&[
        "on(rack, table)",
        "inworkspace(rack)",
        "on(blue_box, table)",
        "beyondworkspace(blue_box)",
    ]);
    let objects = s(&["rack", "hook", "blue_box"]);
    let config = HeldConfig::default();
    let sampler = SamplerConfig::default();
    let a = sample_held_state(&spec, &objects, "hook", 3, &sampler, &config, &table).unwrap();
    let b = sample_held_state(&spec, &objects, "hook", 3, &sampler, &config, &table).unwrap();
    let c = sample_held_state(&spec, &objects, "hook", 4, &sampler, &config, &table).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.state, c.state);
    for h in [&a, &c] {
        let st = &h.state;
        assert_eq!(st.held(), Some("hook"));
        let hook = st.object("hook").unwrap();
        assert!(inhand(hook), "{:?}", hook.pose);
        // The object sits where the grasp says, relative to the gripper.
        let g = st.grasp.as_ref().unwrap().gripper_from_object;
        let expected = st.gripper.compose(&g);
        assert!(expected.distance_to(&hook.pose) < 1e-4);
        // The gripper is above where it picked, not at the home pose.
        assert!((st.gripper.position[2] - 0.4).abs() < 1e-9);
        for p in &spec {
            assert!(holds(st, p).unwrap(), "{p}");
        }
        // Replaying the recorded pick from the recorded scene reproduces the held state.
        let scene = vigil_envs::table::sampler::sample_scene(
            &[
                spec.clone(),
                s(&["on(hook, table)", "inworkspace(hook)", "free(hook)"]),
            ]
            .concat(),
            &objects,
            h.scene_seed,
            &sampler,
            &table,
        )
        .unwrap();
        let r = execute(
            &scene,
            &Primitive::parse("pick(hook)").unwrap(),
            &h.pick_action,
            &table,
        );
        assert!(r.success && r.state == h.state);
    }
    // Grasps differ between seeds: not every held state is the home pose with yaw 0.
    let yaws: Vec<f64> = (0..6)
        .map(|seed| {
            let h = sample_held_state(&spec, &objects, "hook", seed, &sampler, &config, &table)
                .unwrap();
            h.state.grasp.unwrap().gripper_from_object.position[0]
        })
        .collect();
    assert!(yaws.iter().any(|x| (x - yaws[0]).abs() > 1e-3), "{yaws:?}");
    // A box in hand.
    let h = sample_held_state(
        &s(&["on(rack, table)", "inworkspace(rack)"]),
        &s(&["rack", "red_box"]),
        "red_box",
        1,
        &sampler,
        &config,
        &table,
    )
    .unwrap();
    assert_eq!(h.state.held(), Some("red_box"));
    assert!(inhand(h.state.object("red_box").unwrap()));
    // An unknown held object is an error, not a panic.
    assert!(sample_held_state(&spec, &objects, "pink_box", 0, &sampler, &config, &table).is_err());
}

/// Every pick that succeeds with a uniform action lies in the grasp region (so sampling the region
/// gives the uniform proposal's distribution of successful grasps), and the region succeeds far more
/// often.
#[test]
fn uniform_pick_successes_lie_in_the_grasp_region() {
    let table = TableConfig::default();
    for obj in [
        ObjectState::hook(0.5, 0.1, 0.3),
        ObjectState::named_box("cyan_box", 0.55, -0.1, 0.0, -0.7).unwrap(),
    ] {
        let name = obj.name.clone();
        let scene = TableState::new([obj.clone()]);
        let region = grasp_region(&obj);
        let pick = Primitive::Pick { obj: name.clone() };
        let mut rng = vigil_core::rng::seeded(5);
        let (mut inside, mut total) = (0, 0);
        for _ in 0..3000 {
            let a: [f64; 4] = [0; 4].map(|_| rng.random_range(-1.0..1.0));
            if execute(&scene, &pick, &a, &table).success {
                total += 1;
                inside += usize::from(region.iter().any(|b| b.contains(&a)));
            }
        }
        assert!(total >= 10, "{name}: only {total} uniform successes");
        assert_eq!(inside, total, "{name}: successes outside the region");
        let (_, uniform_tries) =
            pick_in_scene(&scene, &name, PickProposal::Uniform, 5000, &mut rng, &table).unwrap();
        let mut region_tries = 0;
        for _ in 0..20 {
            let (found, n) = pick_in_scene(
                &scene,
                &name,
                PickProposal::GraspRegion,
                500,
                &mut rng,
                &table,
            )
            .unwrap();
            assert!(found.is_some());
            region_tries += n;
        }
        assert!(
            (region_tries as f64 / 20.0) * 3.0 < 3000.0 / total as f64,
            "{name}: region {region_tries}/20 tries vs uniform {uniform_tries}"
        );
    }
}

/// The reference's hook (`handle_y = -1`): in its bounding-box frame the handle's axis is at
/// y = -0.09 and the head at x = 0.18 spans y in [-0.09, 0.11], so the head points +y from the handle.
/// Ours has the same shape; with the pick's yaw range [-pi/4, 3pi/4] the reachable grasps are across the
/// handle at yaw 0 and across the head at yaw pi/2, on the head's +y side.
#[test]
fn hook_handedness_matches_the_reference() {
    assert_eq!(HOOK_HANDLE_Y, -1.0);
    // The reference's link positions for handle_y = -1 (head 0.2, handle 0.38, radius 0.02).
    let (head, handle_len, radius) = (0.2_f64, 0.38_f64, 0.02_f64);
    let dy = 0.5 * HOOK_HANDLE_Y.signum() * (((HOOK_HANDLE_Y.abs() - 1.0) * head / 2.0) + radius);
    let ref_handle_y = HOOK_HANDLE_Y * head / 2.0 - dy;
    let ref_head_x = (handle_len - radius) / 2.0;
    let ref_head_span = [-dy - head / 2.0, -dy + head / 2.0];
    assert!((ref_handle_y + 0.09).abs() < 1e-12 && (ref_head_x - 0.18).abs() < 1e-12);
    // Ours, moved to the bounding box's centre.
    let hook = ObjectState::hook(0.0, 0.0, 0.0);
    let (lo, hi) = hook.local_bounds();
    let centre_y = f64::midpoint(lo[1], hi[1]);
    let parts = hook.part_footprints();
    let span = |r: &[[f64; 2]; 4], k: usize| {
        r.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p[k]), b.max(p[k]))
            })
    };
    let (h0, h1) = span(&parts[0], 1);
    assert!((f64::midpoint(h0, h1) - centre_y - ref_handle_y).abs() < 1e-9);
    let (x0, x1) = span(&parts[1], 0);
    assert!((f64::midpoint(x0, x1) - ref_head_x).abs() < 1e-9);
    let (y0, y1) = span(&parts[1], 1);
    // The head's far end (with its radius) matches; it starts at the handle (the reference's head
    // cylinder starts at the handle's axis).
    assert!((y1 - centre_y - ref_head_span[1]).abs() < 1e-9, "{y1}");
    assert!(y0 - centre_y < ref_head_span[0]);
    // Physically: a head grasp at yaw pi/2 on the +y side succeeds, the mirrored one (-y) misses.
    let table = TableConfig::default();
    let scene = TableState::new([ObjectState::hook(0.5, 0.0, 0.0)]);
    let pick = Primitive::parse("pick(hook)").unwrap();
    let yaw = |theta: f64| 2.0 * (theta + FRAC_PI_4) / std::f64::consts::PI - 1.0;
    let on_head = [0.9, 0.8, 0.0, yaw(FRAC_PI_2)];
    let mirrored = [0.9, -0.8, 0.0, yaw(FRAC_PI_2)];
    assert!(execute(&scene, &pick, &on_head, &table).success);
    assert!(!execute(&scene, &pick, &mirrored, &table).success);
    // Across the handle at yaw 0 works; the policy state carries handle_y = -1 (normalised -0.5).
    assert!(execute(&scene, &pick, &[-0.5, 0.0, 0.0, yaw(0.0)], &table).success);
    let st = policy_state(&scene, &["hook"]);
    assert!((st[POLICY_FEATURES + 11] + 0.5).abs() < 1e-12);
}
