//! Geometric scenes from a symbolic specification, by seeded rejection sampling.
//!
//! A specification is a list of propositions (`on(red_box, rack)`, `beyondworkspace(blue_box)`,
//! `not free(hook)`, ...) over any of the predicates in [`super::predicates`], plus optionally more objects
//! that must exist. The sampler:
//! 1. puts the rack at the reference's placement: beyond the workspace at (0.78, 0.00) yaw 0 when
//!    `beyondworkspace(rack)` is asked for (the reference's (0.82, 0.00) would leave the far legs past the
//!    table's 0.9 m edge on our slab), else in the workspace at (0.44, -0.33) yaw pi/2;
//! 2. draws each other object on its support (`on(x, rack)`: the rack's top; `under(x, rack)`: between
//!    its legs; otherwise the table, x in [0.3, 0.85], y in [-0.4, 0.4], narrowed by its zone and
//!    `infront` propositions) with a uniform yaw, redrawing it until every proposition over the objects
//!    placed so far holds and its footprint (grown by 1 cm) touches no earlier object and stays on the
//!    table;
//! 3. accepts the scene when every proposition holds, lets it settle in the simulator, and checks again.
//!
//! Each attempt at a whole scene counts as one try; after `max_tries` the error names the specification
//! and the number of tries.

use super::TableConfig;
use super::physics::Physics;
use super::predicates::{holds, parse_proposition};
use super::state::{
    BOXES, ObjectKind, ObjectState, Pose3, RACK_THICKNESS, TABLE_X, TABLE_Y, TableState, inflate,
    rects_intersect,
};
use crate::{EnvError, Result};

/// Rack placement in the workspace (x, y, yaw).
pub const RACK_IN_WORKSPACE: (f64, f64, f64) = (0.44, -0.33, std::f64::consts::FRAC_PI_2);
/// Rack placement beyond the workspace (x, y, yaw); see the module docs for why not (0.82, 0).
pub const RACK_BEYOND_WORKSPACE: (f64, f64, f64) = (0.78, 0.0, 0.0);

/// All object names the domain knows (the table excluded).
pub fn known_objects() -> Vec<&'static str> {
    let mut v = vec!["rack", "hook"];
    v.extend(BOXES.iter().map(|(n, _)| *n));
    v
}

/// Sampler settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerConfig {
    /// Whole-scene attempts before giving up (2,000).
    pub max_tries: usize,
    /// Draws per object within one attempt (50).
    pub draws_per_object: usize,
    /// Let the scene settle in the simulator and re-check (true).
    pub settle: bool,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            max_tries: 2_000,
            draws_per_object: 50,
            settle: true,
        }
    }
}

/// One parsed proposition, possibly negated.
#[derive(Debug, Clone)]
struct Literal {
    text: String,
    negated: bool,
    args: Vec<String>,
}

fn parse_literal(text: &str) -> Result<Literal> {
    let t = text.trim();
    let (negated, body) = if let Some(rest) = t.strip_prefix("not ") {
        (true, rest.trim())
    } else if let Some(rest) = t.strip_prefix('!') {
        (true, rest.trim())
    } else {
        (false, t)
    };
    let (name, args) = parse_proposition(body)?;
    Ok(Literal {
        text: format!("{name}({})", args.join(", ")),
        negated,
        args,
    })
}

impl Literal {
    /// Whether placing more objects can no longer change the literal once its arguments are placed (or
    /// can only make it false): every positive literal, and negated ones about a single object's own pose.
    fn checked_early(&self) -> bool {
        !self.negated || (self.args.len() == 1 && !self.text.starts_with("free("))
    }
}

fn literal_holds(state: &TableState, l: &Literal) -> Result<bool> {
    Ok(holds(state, &l.text)? != l.negated)
}

/// Samples a scene satisfying `spec` (plus the listed `objects`, which need not appear in it).
///
/// # Errors
/// [`EnvError::InvalidSpec`] for malformed propositions or unknown objects; [`EnvError::Unsatisfiable`]
/// naming the specification and the number of tries when no scene was found.
pub fn sample_scene(
    spec: &[String],
    objects: &[String],
    seed: u64,
    config: &SamplerConfig,
    table: &TableConfig,
) -> Result<TableState> {
    let literals = spec
        .iter()
        .map(|s| parse_literal(s))
        .collect::<Result<Vec<_>>>()?;
    let known = known_objects();
    let mut names: Vec<String> = Vec::new();
    for n in objects
        .iter()
        .cloned()
        .chain(literals.iter().flat_map(|l| l.args.clone()))
    {
        if n == "table" || names.contains(&n) {
            continue;
        }
        if !known.contains(&n.as_str()) {
            return Err(EnvError::InvalidSpec {
                what: n.clone(),
                reason: format!("unknown object (known: table, {})", known.join(", ")),
            });
        }
        names.push(n);
    }
    // Build in the domain's order: rack, hook, boxes.
    names.sort_by_key(|n| known.iter().position(|k| k == n));
    let positive = |pred: &str, a: &str, b: Option<&str>| {
        literals.iter().any(|l| {
            !l.negated
                && l.text.starts_with(&format!("{pred}("))
                && l.args.first().map(String::as_str) == Some(a)
                && b.is_none_or(|b| l.args.get(1).map(String::as_str) == Some(b))
        })
    };
    let mut rng = vigil_core::rng::seeded(seed);
    for _ in 0..config.max_tries {
        let mut placed: Vec<ObjectState> = Vec::new();
        let mut ok = true;
        for name in &names {
            let mut found = None;
            for _ in 0..config.draws_per_object.max(1) {
                let candidate = if name == "rack" {
                    let (x, y, yaw) = if positive("beyondworkspace", "rack", None) {
                        RACK_BEYOND_WORKSPACE
                    } else {
                        RACK_IN_WORKSPACE
                    };
                    ObjectState::rack(x, y, yaw)
                } else {
                    let rack = placed.iter().find(|o| o.kind == ObjectKind::Rack);
                    draw(name, rack, &positive, &mut rng)
                };
                let probe = TableState::new(placed.iter().cloned().chain([candidate.clone()]));
                // Every proposition over the objects placed so far that more objects cannot make true
                // (`free` of an earlier object may depend on this one; `not free(..)` waits for the end).
                let literals_ok = literals.iter().all(|l| {
                    let ready = l.args.iter().all(|a| probe.object(a).is_some());
                    !ready || !l.checked_early() || literal_holds(&probe, l).unwrap_or(false)
                });
                if literals_ok && fits(&candidate, &placed, &positive) {
                    found = Some(candidate);
                    break;
                }
                if name == "rack" {
                    break;
                }
            }
            if let Some(o) = found {
                placed.push(o);
            } else {
                ok = false;
                break;
            }
        }
        if !ok {
            continue;
        }
        let mut state = TableState::new(placed);
        if !all_hold(&state, &literals)? {
            continue;
        }
        if config.settle {
            let mut physics = Physics::new(&state, table.physics);
            physics.settle(table.physics.settle_steps);
            state = physics.state();
            if !all_hold(&state, &literals)? {
                continue;
            }
        }
        return Ok(state);
    }
    Err(EnvError::Unsatisfiable {
        spec: spec.join(", "),
        tries: config.max_tries,
    })
}

fn all_hold(state: &TableState, literals: &[Literal]) -> Result<bool> {
    for l in literals {
        if !literal_holds(state, l)? {
            return Ok(false);
        }
    }
    Ok(true)
}

fn draw(
    name: &str,
    rack: Option<&ObjectState>,
    positive: &dyn Fn(&str, &str, Option<&str>) -> bool,
    rng: &mut impl rand::Rng,
) -> ObjectState {
    let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let size = BOXES
        .iter()
        .find(|(n, _)| *n == name)
        .map_or([0.05; 3], |(_, s)| *s);
    let support = rack.and_then(|r| {
        if positive("on", name, Some("rack")) {
            Some((r, true))
        } else if positive("under", name, Some("rack")) {
            Some((r, false))
        } else {
            None
        }
    });
    let (x, y, bottom) = if let Some((r, on_top)) = support {
        let (lo, hi) = r.local_bounds();
        let m = if on_top {
            size[0].max(size[1]) / 2.0
        } else {
            size[0].max(size[1]) * std::f64::consts::FRAC_1_SQRT_2 + RACK_THICKNESS
        };
        let lx = rng.random_range((lo[0] + m)..(hi[0] - m).max(lo[0] + m + 1e-9));
        let ly = rng.random_range((lo[1] + m)..(hi[1] - m).max(lo[1] + m + 1e-9));
        let w = r.pose.transform_point([lx, ly, 0.0]);
        (w[0], w[1], if on_top { r.max_z() } else { 0.0 })
    } else {
        let (xs, ys) = table_region(name, rack, positive);
        (
            rng.random_range(xs[0]..xs[1]),
            rng.random_range(ys[0]..ys[1]),
            0.0,
        )
    };
    if name == "hook" {
        ObjectState::hook(x, y, yaw)
    } else {
        ObjectState::named_box(name, x, y, bottom, yaw).unwrap_or_else(|| ObjectState {
            name: name.into(),
            kind: ObjectKind::Box,
            pose: Pose3::from_xyz_yaw([x, y, bottom + size[2] / 2.0], yaw),
            size,
        })
    }
}

/// Where on the table to draw `name`'s centre: x in [0.3, 0.85], y in [-0.4, 0.4], narrowed by its zone
/// propositions (workspace: x in [0.40, 0.70]; collision [0.40, 0.50]; operational [0.50, 0.60];
/// obstruction [0.575, 0.70]; beyond the workspace x >= 0.53, where the table's edge allows |xy| >= 0.7)
/// and by `infront(name, rack)` (x from 0.40 to the rack's near edge, y within the rack's span), as the
/// reference's sampler narrows its bounds. Rejection then checks the propositions exactly. An empty
/// intersection falls back to the whole range (and the sampler reports the spec as unsatisfiable).
fn table_region(
    name: &str,
    rack: Option<&ObjectState>,
    positive: &dyn Fn(&str, &str, Option<&str>) -> bool,
) -> ([f64; 2], [f64; 2]) {
    let full: ([f64; 2], [f64; 2]) = ([0.3, 0.85], [-0.4, 0.4]);
    let (mut xs, mut ys) = full;
    let mut narrow = |x: [f64; 2], y: [f64; 2]| {
        xs = [xs[0].max(x[0]), xs[1].min(x[1])];
        ys = [ys[0].max(y[0]), ys[1].min(y[1])];
    };
    let any_y: [f64; 2] = [-1.0, 1.0];
    for (pred, x) in [
        ("inworkspace", [0.40, 0.70]),
        ("incollisionzone", [0.40, 0.50]),
        ("inoperationalzone", [0.50, 0.60]),
        ("inobstructionzone", [0.575, 0.70]),
        ("beyondworkspace", [0.53, 1.0]),
    ] {
        if positive(pred, name, None) {
            narrow(x, any_y);
        }
    }
    if let Some(r) = rack
        && positive("infront", name, Some(&r.name))
    {
        let fp = r.footprint();
        let min_x = fp.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let lo_y = fp.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let hi_y = fp.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        narrow([0.40, min_x], [lo_y, hi_y]);
    }
    if xs[0] < xs[1] && ys[0] < ys[1] {
        (xs, ys)
    } else {
        full
    }
}

/// The candidate stays on the table and clear of the objects placed so far (stacked pairs excepted; an
/// object under the rack must stay clear of its legs only).
fn fits(
    c: &ObjectState,
    placed: &[ObjectState],
    positive: &dyn Fn(&str, &str, Option<&str>) -> bool,
) -> bool {
    if c.kind == ObjectKind::Rack {
        return true;
    }
    let fp = c.footprint();
    let on_table = fp.iter().all(|p| {
        (TABLE_X[0]..=TABLE_X[1]).contains(&p[0]) && (TABLE_Y[0]..=TABLE_Y[1]).contains(&p[1])
    });
    if !on_table {
        return false;
    }
    let grown = inflate(&fp, 0.01);
    placed.iter().all(|o| {
        if o.kind == ObjectKind::Rack {
            let stacked = positive("on", &c.name, Some("rack"));
            let below = positive("under", &c.name, Some("rack"));
            if stacked {
                return true;
            }
            if below {
                // Inside the legs: the footprint within the rack's inner rectangle.
                let inner = inflate(&o.footprint(), -2.0 * RACK_THICKNESS);
                return fp.iter().all(|p| point_in_rect(*p, &inner));
            }
            return !rects_intersect(&grown, &o.footprint());
        }
        let z_overlap = c.min_z() < o.max_z() && o.min_z() < c.max_z();
        !(z_overlap && rects_intersect(&grown, &o.footprint()))
    })
}

fn point_in_rect(p: [f64; 2], r: &[[f64; 2]; 4]) -> bool {
    (0..4).all(|i| {
        let a = r[i];
        let b = r[(i + 1) % 4];
        (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0.0
    })
}
