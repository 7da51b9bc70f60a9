//! Geometric predicates over a [`TableState`], with the reference rules, and the symbolic description of a
//! state (the `on` / `inhand` / `under` relations used in prompts).
//!
//! Rules (metres, radians; the robot base is at the origin):
//! - `inhand(a)`: `z(a) > 0.4 - 0.5 size_z(a)`.
//! - `on(a, b)`: `min_z(a) > max_z(b) - 0.05`, footprints intersect, not `inhand(a)`,
//!   `|min_z(a) - max_z(b)| < 0.04`.
//! - `under(a, b)`: `b` is the rack, `a` is not above it (`min_z(a) <= max_z(b) - 0.05`), footprints
//!   intersect.
//! - `inworkspace(a)`: `x >= 0.40` and `|xy| < 0.70`; `beyondworkspace(a)`: `|xy| >= 0.70`.
//! - Zones (all with `|xy| < 0.70`): collision `0.40 <= x < 0.50`, operational `0.50 <= x < 0.60`,
//!   obstruction `x >= 0.575`.
//! - `infront(a, b)` (the reference's rule): `a`'s centre is nearer the base than `b`'s footprint along x
//!   (`x(a) < min_x(b)`), strictly within `b`'s footprint's y span, and `a` is not under `b`.
//! - `nonblocking(a, b)` (the reference's rule): `b` does not block the straight line from the base to `a`:
//!   the segment from the origin to `a`'s centre misses `b`'s footprint grown (along the world axes) by
//!   `scale * max(size_x(a), size_y(a))`, with `scale` 3.0 for a box behind a box, 3.0 (rack in the
//!   workspace) or 1.5 (rack beyond it) for a box behind the rack, 0.25 for the rack behind the hook, 1 for
//!   those pairs when the obstacle is in neither zone, and no growth for other pairs.
//! - `free(a)` (the reference's rule, in 2-D): `a` is under no object, and no object within a minimum
//!   distance of `a` (box-box and box-hook 0.05 m, box-rack and hook-rack 0.10 m; 0.04 m when the rack is
//!   beyond the workspace or either object is in front of the rack) unless `a` is above it. Held objects
//!   and the table do not count. Distances are between 2-D footprints (the hook's: its handle and head as
//!   two rectangles), where the reference measures closest points in 3-D. "Above" is the reference's
//!   `min_z(a) > max_z(b) - 0.05`, so a box on the table is above the 4 cm hook: `free(box)` ignores the
//!   hook, `free(hook)` does not ignore boxes (as in the reference).
//! - `aligned(a)`: `a`'s yaw is within pi/12 of a multiple of pi/2 (our rule; the reference samples aligned
//!   objects within 0.1 rad of their zone's angle, pi/2 for the rack in the workspace, and never checks it).

use super::state::{
    ObjectKind, ObjectState, PRE_POSE_Z, TableState, rect_distance, rects_intersect,
    segment_hits_polygon,
};

/// Workspace: `x >= WORKSPACE_MIN_X` and `|xy| < WORKSPACE_MAX_RADIUS`.
pub const WORKSPACE_MIN_X: f64 = 0.40;
/// Workspace radius (also the gripper's maximum lift radius).
pub const WORKSPACE_MAX_RADIUS: f64 = 0.70;

/// `inhand(a)` by the reference rule.
pub fn inhand(a: &ObjectState) -> bool {
    a.kind != ObjectKind::Table && a.pose.position[2] > PRE_POSE_Z - 0.5 * a.size[2]
}

/// `on(a, b)` by the reference rule.
pub fn on(a: &ObjectState, b: &ObjectState) -> bool {
    if a.name == b.name || a.kind == ObjectKind::Table {
        return false;
    }
    let (amin, bmax) = (a.min_z(), b.max_z());
    amin > bmax - 0.05
        && (amin - bmax).abs() < 0.04
        && !inhand(a)
        && rects_intersect(&a.footprint(), &b.footprint())
}

/// `under(a, b)`: `b` is the rack, `a` is not above it and their footprints intersect.
pub fn under(a: &ObjectState, b: &ObjectState) -> bool {
    b.kind == ObjectKind::Rack
        && a.name != b.name
        && a.kind != ObjectKind::Table
        && a.min_z() <= b.max_z() - 0.05
        && rects_intersect(&a.footprint(), &b.footprint())
}

/// A point `(x, y)` in the kinematic workspace.
pub fn xy_in_workspace(x: f64, y: f64) -> bool {
    x >= WORKSPACE_MIN_X && x.hypot(y) < WORKSPACE_MAX_RADIUS
}

/// `inworkspace(a)`.
pub fn inworkspace(a: &ObjectState) -> bool {
    xy_in_workspace(a.pose.position[0], a.pose.position[1])
}

/// `beyondworkspace(a)`: `|xy| >= 0.70`.
pub fn beyondworkspace(a: &ObjectState) -> bool {
    a.radius_xy() >= WORKSPACE_MAX_RADIUS
}

/// `incollisionzone(a)`: `0.40 <= x < 0.50`, `|xy| < 0.70`.
pub fn incollisionzone(a: &ObjectState) -> bool {
    let x = a.pose.position[0];
    (0.40..0.50).contains(&x) && a.radius_xy() < WORKSPACE_MAX_RADIUS
}

/// `inoperationalzone(a)`: `0.50 <= x < 0.60`, `|xy| < 0.70`.
pub fn inoperationalzone(a: &ObjectState) -> bool {
    let x = a.pose.position[0];
    (0.50..0.60).contains(&x) && a.radius_xy() < WORKSPACE_MAX_RADIUS
}

/// `inobstructionzone(a)`: `x >= 0.575`, `|xy| < 0.70`.
pub fn inobstructionzone(a: &ObjectState) -> bool {
    a.pose.position[0] >= 0.575 && a.radius_xy() < WORKSPACE_MAX_RADIUS
}

/// `infront(a, b)`: `x(a) < min_x(b)`, `min_y(b) < y(a) < max_y(b)` (over `b`'s footprint) and not
/// `under(a, b)`.
pub fn infront(a: &ObjectState, b: &ObjectState) -> bool {
    if a.name == b.name {
        return false;
    }
    let (lo, hi) = xy_bounds(&b.footprint());
    let [x, y, _] = a.pose.position;
    x < lo[0] && lo[1] < y && y < hi[1] && !under(a, b)
}

/// `(min, max)` of a polygon's vertices.
fn xy_bounds(poly: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    poly.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        },
    )
}

/// The growth scale of `nonblocking(a, b)` for target `a` and obstacle `b` (`None`: no growth).
fn nonblocking_scale(a: &ObjectState, b: &ObjectState) -> Option<f64> {
    let zone = if inworkspace(b) {
        Some(true)
    } else if beyondworkspace(b) {
        Some(false)
    } else {
        None
    };
    let (inside, beyond) = match (a.kind, b.kind) {
        (ObjectKind::Box, ObjectKind::Rack) => (3.0, 1.5),
        (ObjectKind::Box, ObjectKind::Box) => (3.0, 3.0),
        (ObjectKind::Rack, ObjectKind::Hook) => (0.25, 0.25),
        _ => return None,
    };
    Some(match zone {
        Some(true) => inside,
        Some(false) => beyond,
        None => 1.0,
    })
}

/// `nonblocking(a, b)`: the segment from the base to `a`'s centre misses `b`'s (grown) footprint.
pub fn nonblocking(a: &ObjectState, b: &ObjectState) -> bool {
    if a.name == b.name || b.kind == ObjectKind::Table || a.kind == ObjectKind::Table {
        return true;
    }
    let mut poly = b.footprint();
    if let Some(scale) = nonblocking_scale(a, b) {
        let margin = scale * a.size[0].max(a.size[1]);
        let c = [
            poly.iter().map(|p| p[0]).sum::<f64>() / 4.0,
            poly.iter().map(|p| p[1]).sum::<f64>() / 4.0,
        ];
        for p in &mut poly {
            p[0] += (p[0] - c[0]).signum() * margin;
            p[1] += (p[1] - c[1]).signum() * margin;
        }
    }
    let target = [a.pose.position[0], a.pose.position[1]];
    !segment_hits_polygon([0.0, 0.0], target, &poly)
}

/// The minimum clearance `free(a)` asks of `a` from `b` (`None`: the pair does not count).
fn free_distance(state: &TableState, a: &ObjectState, b: &ObjectState) -> Option<f64> {
    use ObjectKind::{Box, Hook, Rack};
    let d = match (a.kind, b.kind) {
        (Box, Box | Hook) | (Hook, Box) => 0.05,
        (Box | Hook, Rack) | (Rack, Box | Hook) => 0.10,
        _ => return None,
    };
    let racks = || state.objects.iter().filter(|o| o.kind == Rack);
    let in_front = |o: &ObjectState| racks().any(|r| infront(o, r));
    let relaxed = (b.kind == Rack && beyondworkspace(b)) || in_front(a) || in_front(b);
    Some(if relaxed { 0.04 } else { d })
}

/// `a` is above `b`: `min_z(a) > max_z(b) - 0.05`.
fn above(a: &ObjectState, b: &ObjectState) -> bool {
    a.min_z() > b.max_z() - 0.05
}

/// `free(a)` by the rule in the module docs.
pub fn free(state: &TableState, a: &ObjectState) -> bool {
    if a.kind == ObjectKind::Table {
        return true;
    }
    let parts = a.part_footprints();
    state
        .objects
        .iter()
        .filter(|o| o.name != a.name && o.kind != ObjectKind::Table && !inhand(o))
        .all(|o| {
            if under(a, o) {
                return false;
            }
            let Some(min) = free_distance(state, a, o) else {
                return true;
            };
            let theirs = o.part_footprints();
            let distance = parts
                .iter()
                .flat_map(|p| theirs.iter().map(move |q| rect_distance(p, q)))
                .fold(f64::INFINITY, f64::min);
            distance >= min || above(a, o)
        })
}

/// `aligned(a)`: `a`'s frame lines up with the world's up to a quarter turn (yaw within pi/12 of a
/// multiple of pi/2; the reference aligns the rack at pi/2 in the workspace and at 0 beyond it).
pub fn aligned(a: &ObjectState) -> bool {
    let q = std::f64::consts::FRAC_PI_2;
    let yaw = a.pose.yaw_rad().rem_euclid(q);
    let d = yaw.min(q - yaw);
    d <= std::f64::consts::PI / 12.0
}

/// Upright: `|local z . world z| >= 0.99`.
pub fn upright(a: &ObjectState) -> bool {
    a.upright_dot() >= 0.99
}

/// The symbolic description of a state: `inhand(a)`, then `on(a, b)` and `under(a, b)` over all ordered
/// pairs of objects, in object order, e.g. `["inhand(hook)", "on(red_box, table)", "under(cyan_box, rack)"]`.
pub fn describe(state: &TableState) -> Vec<String> {
    let mut out = Vec::new();
    for a in &state.objects {
        if inhand(a) {
            out.push(format!("inhand({})", a.name));
        }
    }
    for a in &state.objects {
        for b in &state.objects {
            if on(a, b) {
                out.push(format!("on({}, {})", a.name, b.name));
            }
        }
    }
    for a in &state.objects {
        for b in &state.objects {
            if under(a, b) {
                out.push(format!("under({}, {})", a.name, b.name));
            }
        }
    }
    out
}

/// Evaluates one proposition `pred(a)` or `pred(a, b)` (any predicate above, `upright` included).
///
/// # Errors
/// [`crate::EnvError::InvalidSpec`] for an unknown predicate, a wrong number of arguments or an unknown
/// object.
pub fn holds(state: &TableState, proposition: &str) -> crate::Result<bool> {
    let (name, args) = parse_proposition(proposition)?;
    let obj = |n: &str| {
        state.object(n).ok_or_else(|| crate::EnvError::InvalidSpec {
            what: proposition.to_owned(),
            reason: format!("unknown object `{n}` (known: {})", state.names().join(", ")),
        })
    };
    let bad_arity = || crate::EnvError::InvalidSpec {
        what: proposition.to_owned(),
        reason: format!("`{name}` takes a different number of arguments"),
    };
    Ok(match (name.as_str(), args.as_slice()) {
        ("on", [a, b]) => on(obj(a)?, obj(b)?),
        ("under", [a, b]) => under(obj(a)?, obj(b)?),
        ("infront", [a, b]) => infront(obj(a)?, obj(b)?),
        ("nonblocking", [a, b]) => nonblocking(obj(a)?, obj(b)?),
        ("inhand", [a]) => inhand(obj(a)?),
        ("inworkspace", [a]) => inworkspace(obj(a)?),
        ("beyondworkspace", [a]) => beyondworkspace(obj(a)?),
        ("incollisionzone", [a]) => incollisionzone(obj(a)?),
        ("inoperationalzone", [a]) => inoperationalzone(obj(a)?),
        ("inobstructionzone", [a]) => inobstructionzone(obj(a)?),
        ("free", [a]) => free(state, obj(a)?),
        ("aligned", [a]) => aligned(obj(a)?),
        ("upright", [a]) => upright(obj(a)?),
        (
            "on" | "under" | "infront" | "nonblocking" | "inhand" | "inworkspace"
            | "beyondworkspace" | "incollisionzone" | "inoperationalzone" | "inobstructionzone"
            | "free" | "aligned" | "upright",
            _,
        ) => return Err(bad_arity()),
        _ => {
            return Err(crate::EnvError::InvalidSpec {
                what: proposition.to_owned(),
                reason: format!("unknown predicate `{name}`"),
            });
        }
    })
}

/// Splits `name(a, b)` into its name and arguments (trimmed; spaces inside names become `_`).
///
/// # Errors
/// [`crate::EnvError::InvalidSpec`] for malformed text.
pub fn parse_proposition(text: &str) -> crate::Result<(String, Vec<String>)> {
    let bad = |reason: &str| crate::EnvError::InvalidSpec {
        what: text.to_owned(),
        reason: reason.to_owned(),
    };
    let t = text.trim();
    let open = t.find('(').ok_or_else(|| bad("expected `name(args)`"))?;
    let close = t.rfind(')').ok_or_else(|| bad("missing `)`"))?;
    if close < open || !t[close + 1..].trim().is_empty() {
        return Err(bad("expected `name(args)`"));
    }
    let name = t[..open].trim().to_lowercase();
    if name.is_empty() {
        return Err(bad("empty predicate name"));
    }
    let args: Vec<String> = t[open + 1..close]
        .split(',')
        .map(|a| a.trim().replace(' ', "_"))
        .filter(|a| !a.is_empty())
        .collect();
    Ok((name, args))
}
