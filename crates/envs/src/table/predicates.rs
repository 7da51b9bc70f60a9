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
//! - The sampling predicates the reference facts name without rules get these (documented) ones:
//!   `infront(a, b)`: `a` is nearer the base than `b` along the ray to `b` (`x(a) < x(b)`) and their
//!   footprints overlap in y; `nonblocking(a, b)`: `a` is not in the corridor from the base to `b` (the
//!   corridor is as wide as `b`'s footprint plus 0.05 m a side); `free(a)`: no other movable object's
//!   footprint comes within 0.05 m of `a`'s; `aligned(a)`: `a`'s yaw is within pi/12 of 0 (mod pi).

use super::state::{ObjectKind, ObjectState, PRE_POSE_Z, TableState, inflate, rects_intersect};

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

fn y_span(o: &ObjectState) -> (f64, f64) {
    o.footprint()
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        })
}

/// `infront(a, b)`: `x(a) < x(b)` and the footprints overlap in y.
pub fn infront(a: &ObjectState, b: &ObjectState) -> bool {
    let (a0, a1) = y_span(a);
    let (b0, b1) = y_span(b);
    a.name != b.name && a.pose.position[0] < b.pose.position[0] && a1 > b0 && b1 > a0
}

/// `nonblocking(a, b)`: `a` is outside the corridor from the base to `b`.
pub fn nonblocking(a: &ObjectState, b: &ObjectState) -> bool {
    if a.name == b.name {
        return true;
    }
    let pb = [b.pose.position[0], b.pose.position[1]];
    let len = pb[0].hypot(pb[1]).max(1e-9);
    let u = [pb[0] / len, pb[1] / len];
    let n = [-u[1], u[0]];
    let half_width = |o: &ObjectState| {
        o.footprint()
            .iter()
            .map(|p| {
                let d = [p[0] - o.pose.position[0], p[1] - o.pose.position[1]];
                (d[0] * n[0] + d[1] * n[1]).abs()
            })
            .fold(0.0, f64::max)
    };
    let corridor = half_width(b) + 0.05;
    // `a`'s footprint corners in the ray frame.
    let pts = a
        .footprint()
        .map(|p| (p[0] * u[0] + p[1] * u[1], p[0] * n[0] + p[1] * n[1]));
    let along_min = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let lat_min = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let lat_max = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let in_corridor = lat_max > -corridor && lat_min < corridor && along_min < len;
    !in_corridor
}

/// `free(a)`: no other movable object (box or hook) within 0.05 m of `a`'s footprint.
pub fn free(state: &TableState, a: &ObjectState) -> bool {
    let grown = inflate(&a.footprint(), 0.05);
    state
        .objects
        .iter()
        .filter(|o| o.name != a.name && matches!(o.kind, ObjectKind::Box | ObjectKind::Hook))
        .all(|o| !rects_intersect(&grown, &o.footprint()))
}

/// `aligned(a)`: yaw within pi/12 of 0 modulo pi.
pub fn aligned(a: &ObjectState) -> bool {
    let yaw = a.pose.yaw_rad().rem_euclid(std::f64::consts::PI);
    let d = yaw.min(std::f64::consts::PI - yaw);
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
pub(crate) fn parse_proposition(text: &str) -> crate::Result<(String, Vec<String>)> {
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
